//! `ksel._ksel`: selector-core for Python. One implementation serves the
//! Cortex-M4F firmware, host-harness and Python, so a decision, a trigger
//! firing or a streamed target here is the firmware's, bit for bit.
//!
//! * [`image`]: a `.ksel` image, its header, profile and provenance, and
//!   the selector's decision (f32 or q8, as the image says);
//! * [`trigger`]: the stale-plan trigger;
//! * [`ensemble`]: the temporal-ensembling buffer;
//! * [`executor`]: the firmware's chunk executor, driven as the link drives it;
//! * [`errors`]: one Python exception per selector-core error kind.

use pyo3::prelude::*;

mod arrays;
mod ensemble;
mod errors;
mod executor;
mod image;
mod owned;
mod trigger;

/// The extension module.
#[pymodule]
fn _ksel(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("FORMAT_VERSION", selector_core::image::FORMAT_VERSION)?;
    m.add("LINK_VERSION", selector_core::link::LINK_VERSION)?;
    m.add("ACTION_DIM", selector_core::link::ACTION_DIM)?;
    m.add("ACT_DECAY", selector_core::chunk::ensemble::ACT_DECAY)?;
    errors::register(m)?;
    m.add_class::<image::Image>()?;
    m.add_class::<image::Decision>()?;
    m.add_class::<trigger::StaleTrigger>()?;
    m.add_class::<ensemble::Ensemble>()?;
    m.add_class::<executor::Executor>()?;
    m.add_class::<executor::Step>()?;
    Ok(())
}
