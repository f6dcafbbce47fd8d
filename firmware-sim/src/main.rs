//! The chunk-executor firmware: boots, validates the selector image in its
//! flash slot, reports over the UART link, then serves the host: one decision
//! per chunk, one joint target per control tick.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use firmware_sim::board::{self, Clock};
use firmware_sim::executor::{Executor, Link};
use firmware_sim::semihosting;
use firmware_sim::uart::Uart;
use selector_core::link::{decode_frame, encode_frame, FrameReceiver, HostMessage, McuMessage, Mode, Received};
use selector_core::Error;

/// Receive buffer: a paper-size Chunk (1536 features + 100 x 14 actions) is
/// about 11.8 KB framed.
const RX_BYTES: usize = 16 * 1024;
/// Transmit buffers: the largest MCU message is a Decision or Report.
const TX_BYTES: usize = 512;

struct UartLink {
    uart: Uart,
    scratch: [u8; TX_BYTES],
    frame: [u8; TX_BYTES + TX_BYTES / 128 + 4],
}

impl Link for UartLink {
    fn send(&mut self, message: &McuMessage) {
        match encode_frame(message, &mut self.scratch, &mut self.frame) {
            Ok(frame) => {
                let n = frame.len();
                let frame = &self.frame[..n];
                self.uart.write_all(frame);
            }
            Err(e) => semihosting::println(format_args!("link: cannot encode a reply: {e}")),
        }
    }
}

static mut EXECUTOR: Executor = Executor::new();
static mut RECEIVER: FrameReceiver<RX_BYTES> = FrameReceiver::new();

#[entry]
fn main() -> ! {
    board::paint_stack();
    let peripherals = cortex_m::Peripherals::take();
    let Some(peripherals) = peripherals else { semihosting::exit(false) };
    let clock = Clock::start(peripherals.SYST);
    // SAFETY: `main` runs once, single-threaded, with no interrupt handlers;
    // these are the only references ever made to the two statics.
    let (executor, receiver) =
        unsafe { (&mut *core::ptr::addr_of_mut!(EXECUTOR), &mut *core::ptr::addr_of_mut!(RECEIVER)) };
    let mut link = UartLink { uart: Uart::init(), scratch: [0; TX_BYTES], frame: [0; TX_BYTES + TX_BYTES / 128 + 4] };

    let boot = executor.boot(board::image_slot());
    match boot.mode {
        Mode::Adaptive => {
            semihosting::println(format_args!("boot: selector image valid, dims {:?}, kind {}", boot.dims, boot.kind))
        }
        Mode::Fallback => semihosting::println(format_args!(
            "boot: no valid selector image ({}): fixed-k fallback, K = {}",
            Error::code_name(boot.image_error),
            boot.chunk_len
        )),
    }
    executor.resend(&mut link);

    loop {
        let Some(byte) = link.uart.try_read() else { continue };
        match receiver.push(byte) {
            Received::Pending => {}
            Received::Oversized => executor.counters.oversized += 1,
            Received::Frame(len) => match decode_frame::<HostMessage<'_>>(receiver.frame(len)) {
                Ok(message) => {
                    executor.counters.frames_ok += 1;
                    executor.handle(message, &mut link, &clock);
                }
                Err(Error::FrameCobs) => executor.counters.bad_cobs += 1,
                Err(Error::FrameCrc) => executor.counters.bad_crc += 1,
                Err(_) => executor.counters.unknown += 1,
            },
        }
    }
}
