"""The chunk rules the plugin runs, and the executor each one needs.

Every rule is the firmware's chunk executor (`ksel.Executor`), configured:

* `selector`: a `.ksel` image picks k' for each chunk;
* `trigger`: at most `k` actions, cut by the stale-plan trigger (`threshold`);
* `fixed_te`: the first `k` actions of every chunk, ensembled (`fixed_k<N>_te`);
* `fixed`: the first `k` actions, plain (`fixed_k<N>`; 100 is vanilla ACT).

`ChunkRule` drives it one control step at a time, as `select_action` is
called: it says when ACT must be queried and gives the next target. This
module imports no LeRobot, so it is tested without it.
"""

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

import ksel

#: The rule names `--policy.rule` takes.
RULES = ("selector", "trigger", "fixed_te", "fixed")

#: The trigger's shortest chunk, as host-harness's `stale_cut` rules.
MIN_CUT = 10


def make_executor(
    rule: str,
    *,
    image: str | None = None,
    k: int = 100,
    threshold: float = 0.2,
    latency_steps: int = 0,
) -> ksel.Executor:
    """The executor of `rule` (see the module docs)."""
    if rule not in RULES:
        raise ValueError(f"unknown rule {rule!r}: one of {', '.join(RULES)}")
    if (rule == "selector") != (image is not None):
        raise ValueError("the selector rule, and only it, needs an image (--policy.image=F.ksel)")
    if rule != "selector" and not 1 <= k <= 100:
        raise ValueError(f"k must be 1..100, not {k}")
    if rule == "selector":
        return ksel.Executor(ksel.Image.load(image), latency_steps=latency_steps)
    return ksel.Executor(
        max_k=k,
        stale_threshold=threshold if rule == "trigger" else None,
        stale_min_steps=MIN_CUT,
        ensembled_fallback=rule in ("trigger", "fixed_te"),
        latency_steps=latency_steps,
    )


@dataclass
class ChunkRule:
    """One episode's chunk execution over `executor`, one control step at a
    time, in the world that stops (ACT's query costs no steps).

    `query()` is called when the executor asks for a chunk; it returns ACT's
    chunk (float32, (K, 14), in joint units) and its encoder features
    (float32, 3 x d_model).
    """

    executor: ksel.Executor
    #: Send the measured joints with each tick (the trigger reads them).
    measured: bool = False
    #: k' of each decision, in order: the actions run, when the trigger cut
    #: the chunk (as host-harness records it).
    ks: list[int] = field(default_factory=list)
    _ran: int = 0

    def next_target(
        self,
        query: Callable[[], tuple[np.ndarray, np.ndarray]],
        joints: np.ndarray | None = None,
    ) -> np.ndarray:
        """The target of this control step (float32, 14 values); `joints`
        are the joints measured now, after the last target ran."""
        if not self.ks:
            step = self._give(query(), first=True)
        else:
            step = self.executor.tick(joints if self.measured else None)
            if step.need_chunk:
                self.ks[-1] = self._ran
                step = self._give(query(), first=False)
        self._ran += 1
        return step.target

    def _give(self, chunk_and_features: tuple[np.ndarray, np.ndarray], first: bool) -> ksel.Step:
        chunk, features = chunk_and_features
        decision, step = self.executor.chunk(chunk, features, first_of_episode=first)
        if step is None:
            raise RuntimeError("the executor streamed no target for the chunk it asked for")
        self.ks.append(decision.k)
        self._ran = 0
        return step
