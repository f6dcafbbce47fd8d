"""The LeRobot plugin's rule logic, without LeRobot: each rule's executor,
the step-by-step driver `select_action` uses, and its refusals."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "lerobot_policy_ksel"))

from lerobot_policy_ksel.rules import ChunkRule, make_executor  # noqa: E402

import lerobot_policy_ksel as plugin  # noqa: E402

IMAGE = "weights/selector/sim_transfer_cube_human.f32.ksel"


def chunk(n: int) -> np.ndarray:
    rows = np.arange(100, dtype=np.float32)[:, None] + np.float32(1000 * n)
    return np.repeat(rows, 14, axis=1)


def test_the_plugin_imports_without_lerobot_and_names_its_rules():
    assert plugin.RULES == ("selector", "trigger", "fixed_te", "fixed")
    assert not hasattr(plugin, "KselPolicy"), "LeRobot is not installed here"


def test_a_fixed_rule_queries_every_k_steps_and_runs_the_chunk_from_its_start():
    rule = ChunkRule(make_executor("fixed", k=30))
    queries = []

    def query():
        queries.append(len(queries))
        return chunk(len(queries) - 1), np.zeros(0, np.float32)

    targets = [rule.next_target(query)[0] for _ in range(65)]
    assert len(queries) == 3 and rule.ks == [30, 30, 30]
    assert targets[:3] == [0.0, 1.0, 2.0] and targets[30] == 1000.0 and targets[64] == 2004.0


def test_the_selector_decides_on_the_features_it_is_given(root):
    rule = ChunkRule(make_executor("selector", image=str(root / IMAGE)))
    feats = np.zeros(768, np.float32)
    rule.next_target(lambda: (chunk(0), feats))
    image = plugin.rules.ksel.Image.load(root / IMAGE)
    assert rule.ks == [image.decide(feats).k]


def test_the_trigger_records_the_actions_its_cut_chunk_ran():
    rule = ChunkRule(make_executor("trigger", k=70, threshold=0.05), measured=True)
    queries = []

    def query():
        queries.append(1)
        return chunk(len(queries) - 1), np.zeros(0, np.float32)

    sent = rule.next_target(query)
    for step in range(1, 40):
        # The joints track the plan until step 15, then one is blocked.
        measured = sent - np.float32(0.01)
        if step >= 15:
            measured[3] -= np.float32(0.5)
        sent = rule.next_target(query, measured)
    assert rule.ks[0] == 15, rule.ks
    assert len(queries) >= 2


def test_bad_rules_are_refused_with_what_to_do(root):
    with pytest.raises(ValueError, match="unknown rule 'fast'"):
        make_executor("fast")
    with pytest.raises(ValueError, match="needs an image"):
        make_executor("selector")
    with pytest.raises(ValueError, match="needs an image"):
        make_executor("fixed", image=str(root / IMAGE))
    with pytest.raises(ValueError, match="k must be 1..100"):
        make_executor("fixed_te", k=0)
