"""lerobot_policy_ksel: a LeRobot plugin that runs a LeRobot ACT with ksel's
adaptive chunk rules (`--policy.type=ksel`).

LeRobot imports every installed `lerobot_policy_*` package
(`register_third_party_plugins`), and this import registers the `ksel`
policy type. The rule logic (`rules.py`) needs only ksel and NumPy.
"""

from .rules import RULES, ChunkRule, make_executor

__all__ = ["RULES", "ChunkRule", "make_executor"]

try:  # LeRobot present: register the policy type.
    from .configuration_ksel import KselConfig
    from .modeling_ksel import KselPolicy
    from .processor_ksel import make_ksel_pre_post_processors

    __all__ += ["KselConfig", "KselPolicy", "make_ksel_pre_post_processors"]
except ImportError as e:  # pragma: no cover - exercised only without lerobot
    if e.name is None or not e.name.startswith(("lerobot", "torch")):
        raise
