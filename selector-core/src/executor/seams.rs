//! The executor's hardware seams: the link to the host and the board's
//! timer and stack probe, small traits so that the executor is tested on the
//! host with fakes and runs on the Cortex-M4F with the real ones.

use crate::link::McuMessage;

/// Sends messages to the host.
pub trait Link {
    /// Sends one message.
    fn send(&mut self, message: &McuMessage);
}

/// What the executor needs from the board.
pub trait Board {
    /// An opaque start mark of the selector timer (SysTick on the MCU).
    fn mark(&self) -> u32;
    /// Timer ticks since `mark`.
    fn since(&self, mark: u32) -> u32;
    /// Deepest stack use so far, in bytes (reported in the counters).
    fn stack_high_water(&self) -> u32;
}
