//! The CMSDK APB UART (UART0 of mps2-an386), polled.

/// UART0's register block.
const BASE: usize = 0x4000_4000;
const DATA: usize = BASE;
const STATE: usize = BASE + 0x04;
const CTRL: usize = BASE + 0x08;
const BAUDDIV: usize = BASE + 0x10;

const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;

fn read(addr: usize) -> u32 {
    // SAFETY: `addr` is one of UART0's word-aligned registers, always mapped on
    // this board; reading them has no side effect beyond the device's own.
    unsafe { core::ptr::read_volatile(addr as *const u32) }
}

fn write(addr: usize, value: u32) {
    // SAFETY: as for `read`; only this module touches UART0.
    unsafe { core::ptr::write_volatile(addr as *mut u32, value) }
}

/// The polled UART.
pub struct Uart;

impl Uart {
    /// Enables transmit and receive. QEMU ignores the baud rate but refuses a
    /// divider below 16.
    pub fn init() -> Self {
        write(BAUDDIV, 16);
        write(CTRL, 0b11);
        Uart
    }

    /// Sends bytes, waiting while the transmit buffer is full.
    pub fn write_all(&mut self, bytes: &[u8]) {
        for &b in bytes {
            while read(STATE) & STATE_TX_FULL != 0 {}
            write(DATA, b as u32);
        }
    }

    /// A received byte, if one is waiting.
    pub fn try_read(&mut self) -> Option<u8> {
        if read(STATE) & STATE_RX_FULL != 0 {
            Some(read(DATA) as u8)
        } else {
            None
        }
    }
}
