"""The `ksel` type's processors: the ACT's own, with two changes.

* Before normalisation, the measured joints are kept as they came
  (`RAW_STATE`): the stale-plan trigger reads joints, not their z-scores.
* The policy returns targets in joint units (it un-normalises each chunk
  before the executor runs it, so that ensembling averages what the robot
  is sent, as on the firmware), so the postprocessor drops the ACT's
  un-normaliser.
"""

from dataclasses import dataclass

from lerobot.processor import (
    ObservationProcessorStep,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
    UnnormalizerProcessorStep,
    batch_to_transition,
    policy_action_to_transition,
    transition_to_batch,
    transition_to_policy_action,
)
from lerobot.utils.constants import OBS_STATE

#: The observation key of the joints as measured.
RAW_STATE = "observation.ksel_raw_state"


@ProcessorStepRegistry.register("ksel_keep_raw_state")
@dataclass
class KeepRawState(ObservationProcessorStep):
    """Copies the joints before the normaliser changes them."""

    def observation(self, observation):
        if OBS_STATE in observation:
            observation[RAW_STATE] = observation[OBS_STATE].clone()
        return observation

    def transform_features(self, features):
        return features


def act_processors(act_path: str):
    """The ACT's own pre- and postprocessor, as saved with it."""
    pre = PolicyProcessorPipeline.from_pretrained(
        act_path,
        config_filename="policy_preprocessor.json",
        to_transition=batch_to_transition,
        to_output=transition_to_batch,
    )
    post = PolicyProcessorPipeline.from_pretrained(
        act_path,
        config_filename="policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    return pre, post


def make_ksel_pre_post_processors(config, dataset_stats=None):
    """The processors `lerobot-eval` runs around a `ksel` policy."""
    pre, post = act_processors(config.act_path)
    pre.steps = [KeepRawState(), *pre.steps]
    post.steps = [s for s in post.steps if not isinstance(s, UnnormalizerProcessorStep)]
    return pre, post
