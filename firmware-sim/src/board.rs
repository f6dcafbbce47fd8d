//! Board facts: the image slot, SysTick timing, and the painted stack.

use cortex_m::peripheral::{syst::SystClkSource, SYST};

extern "C" {
    static __image_slot_start: u8;
    static __image_slot_end: u8;
    static _stack_start: u32;
    static __sheap: u32;
}

/// The selector image slot in flash.
pub fn image_slot() -> &'static [u8] {
    // SAFETY: the linker script defines the slot as mapped, read-only flash
    // that nothing else uses; it lives for the whole program.
    unsafe {
        let start = core::ptr::addr_of!(__image_slot_start);
        let end = core::ptr::addr_of!(__image_slot_end);
        core::slice::from_raw_parts(start, end as usize - start as usize)
    }
}

/// SysTick as a free-running 24-bit down-counter at the core clock (25 MHz).
/// Under QEMU `-icount shift=0` one instruction takes 1 ns, so one tick is
/// exactly 40 instructions.
pub struct Clock {
    syst: SYST,
}

/// Instructions per SysTick tick under `-icount shift=0` at 25 MHz.
pub use selector_core::limits::INSTRUCTIONS_PER_TICK;

const RELOAD: u32 = 0x00ff_ffff;

impl Clock {
    /// Starts SysTick.
    pub fn start(mut syst: SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_counter();
        Clock { syst }
    }

    /// The counter's current value.
    pub fn now(&self) -> u32 {
        let _ = &self.syst;
        SYST::get_current()
    }

    /// Ticks elapsed since `start` (one wrap at most: 0.67 s of virtual time).
    pub fn since(&self, start: u32) -> u32 {
        start.wrapping_sub(self.now()) & RELOAD
    }
}

const PAINT: u32 = 0x5afe_57ac;
/// How far below the stack top the paint reaches.
const PAINTED_BYTES: usize = 256 * 1024;

fn stack_bounds() -> (usize, usize) {
    // Linker symbols: only their addresses are used.
    let top = core::ptr::addr_of!(_stack_start) as usize;
    let heap = core::ptr::addr_of!(__sheap) as usize;
    (top.saturating_sub(PAINTED_BYTES).max(heap), top)
}

/// Paints the unused stack below the current stack pointer.
pub fn paint_stack() {
    let (low, _) = stack_bounds();
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = low;
    while p + 64 < sp {
        // SAFETY: [low, sp - 64) is RAM between the static data and the live
        // stack frames; nothing else uses it yet.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used (top minus the lowest overwritten paint word).
pub fn stack_high_water() -> u32 {
    let (low, top) = stack_bounds();
    let mut p = low;
    // SAFETY: reads of RAM inside the painted range.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    (top - p) as u32
}

/// The board as the executor sees it: SysTick for timing the selector, and
/// the painted stack's high-water mark.
impl crate::executor::Board for Clock {
    fn mark(&self) -> u32 {
        self.now()
    }
    fn since(&self, mark: u32) -> u32 {
        Clock::since(self, mark)
    }
    fn stack_high_water(&self) -> u32 {
        stack_high_water()
    }
}
