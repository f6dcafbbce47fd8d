"""Each task's policy chosen on the validation seeds, as results/stale/select.py
printed it into results/stale/selector_choice.txt (a `== <task>: ...` line,
then `chosen: <policy>`; rewritten by results/stale/choices.sh). Imported by
results/readme_results.py and results/te/against_te.py.

A distilled selector's validation rows carry their length bias
(`adaptive_te_distill_b<bias>`, `adaptive_te_distill300_b<bias>[_stale_<x>]`);
the one chosen runs on the test seeds without it (`adaptive_te_distill`,
`adaptive_te_distill300[_stale_<x>]`: results/distill/runs.sh, val200.sh), so
that is the name returned."""
raise SystemExit(f"{__file__}: superseded by host-harness (table, frontier, choose) and experiments/*.toml; kept as a record")
import re


def validation_choices(path="results/stale/selector_choice.txt"):
    """{task: chosen policy} for the tasks the file names."""
    chosen, task = {}, None
    for line in open(path):
        if line.startswith("== "):
            task = line[3:].split(":")[0]
        elif line.startswith("chosen: ") and task:
            chosen[task] = re.sub(r"^adaptive_te_(distill[0-9]*)_b[0-9.]+((_stale_[0-9.]+)?)$", r"adaptive_te_\1\2", line.split()[1])
    return chosen
