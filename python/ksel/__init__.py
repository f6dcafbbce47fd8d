"""ksel: adaptive action chunking for ACT, from the ksel microcontroller core.

Everything here is selector-core, the `no_std` Rust crate the Cortex-M4F
firmware runs, so a decision, a trigger firing or a streamed target is the
firmware's bit for bit:

* `Image`: a `.ksel` selector image (header, profile, provenance) and its
  decisions, in the image's own numbers (f32 or q8);
* `StaleTrigger`: ends a chunk early when the measured joints leave the plan;
* `Ensemble`: the temporal-ensembling buffer;
* `Executor`: the firmware's chunk executor: chunks and measured joints in,
  one joint target per control step and "request now" signals out.

Errors are `KselError` (a `ValueError`) or one of its subclasses, one per
error kind of the core (`CrcMismatch`, `NonFiniteInput`, ...), each with
the stable `code` the firmware reports.
"""

from . import _ksel
from ._ksel import (
    ACT_DECAY,
    ACTION_DIM,
    FORMAT_VERSION,
    LINK_VERSION,
    Decision,
    Ensemble,
    Executor,
    Image,
    KselError,
    StaleTrigger,
    Step,
    __version__,
)

#: The exception class of each core error kind, by name.
ERRORS = {
    name: getattr(_ksel, name)
    for name in dir(_ksel)
    if isinstance(getattr(_ksel, name), type)
    and issubclass(getattr(_ksel, name), KselError)
    and getattr(_ksel, name) is not KselError
}
globals().update(ERRORS)

__all__ = [
    "ACTION_DIM",
    "ACT_DECAY",
    "ERRORS",
    "FORMAT_VERSION",
    "LINK_VERSION",
    "Decision",
    "Ensemble",
    "Executor",
    "Image",
    "KselError",
    "StaleTrigger",
    "Step",
    "__version__",
    *sorted(ERRORS),
]
