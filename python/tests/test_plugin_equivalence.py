"""The committed equivalence of the LeRobot plugin under lerobot-eval with
host-harness eval (results/lerobot/plugin_equivalence.json, written by
`cargo xtask lerobot-plugin`): its count is its episodes' count, every rule
the plugin offers that host-harness also runs was compared, and every
compared episode names both sides."""

import json

import pytest

RESULT = "results/lerobot/plugin_equivalence.json"


@pytest.fixture(scope="module")
def result(root):
    path = root / RESULT
    if not path.exists():
        pytest.fail(f"{RESULT} is missing: run `cargo xtask lerobot-plugin`")
    return json.loads(path.read_text())


def test_the_count_of_differing_episodes_is_what_the_episodes_say(result):
    compared = result["compared"]
    assert result["episodes"] == len(compared) >= 8
    assert result["episodes_differing"] == sum(not e["same"] for e in compared)
    for e in compared:
        same = all(
            e["host_harness"][k] == e["lerobot_eval"][k] for k in ("success", "max_reward", "ks")
        )
        assert e["same"] == same, e


def test_every_rule_was_compared_on_distinct_seeds(result):
    rules = {e["rule"] for e in result["compared"]}
    assert rules == {"selector", "selector_random", "fixed_te", "trigger"}
    for rule in rules:
        seeds = [e["seed"] for e in result["compared"] if e["rule"] == rule]
        assert len(seeds) == len(set(seeds)) >= 2, rule
    assert result["lerobot"] == "0.6.1"
