"""`KselConfig`: the `ksel` policy type: a LeRobot ACT and a ksel chunk rule."""

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.optim.optimizers import AdamWConfig

from .rules import RULES


@PreTrainedConfig.register_subclass("ksel")
@dataclass
class KselConfig(PreTrainedConfig):
    """`--policy.type=ksel --policy.act_path=DIR --policy.rule=RULE ...`.

    act_path: the LeRobot ACT (a `save_pretrained` folder, with its
        processors); it is loaded with `ACTPolicy.from_pretrained`.
    rule: `selector` (with `image`), `trigger` (`k`, `threshold`),
        `fixed_te` or `fixed` (`k`); see `lerobot_policy_ksel.rules`.
    decisions_log: a JSON-lines file that gets each episode's k' sequence.
    """

    act_path: str = ""
    rule: str = "selector"
    image: str | None = None
    k: int = 100
    threshold: float = 0.2
    decisions_log: str | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.rule not in RULES:
            raise ValueError(f"--policy.rule must be one of {', '.join(RULES)}, not {self.rule!r}")

    # Inference only: ksel's selectors are trained by host-harness.
    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=0.0)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.act_path:
            raise ValueError("--policy.act_path must name the LeRobot ACT to run")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None
