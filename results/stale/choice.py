"""Each task's policy chosen on the validation seeds, as results/stale/select.py
printed it into results/stale/selector_choice.txt (a `== <task>: ...` line,
then `chosen: <policy>`). Imported by results/readme_results.py and
results/te/against_te.py."""


def validation_choices(path="results/stale/selector_choice.txt"):
    """{task: chosen policy} for the tasks the file names."""
    chosen, task = {}, None
    for line in open(path):
        if line.startswith("== "):
            task = line[3:].split(":")[0]
        elif line.startswith("chosen: ") and task:
            chosen[task] = line.split()[1]
    return chosen
