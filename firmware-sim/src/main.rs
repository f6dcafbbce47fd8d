//! The chunk-executor firmware: boots, validates the selector image in its
//! flash slot, reports over the UART link, then serves the host: one decision
//! per chunk, one joint target per control tick.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use firmware_sim::board::{self, Clock};
use firmware_sim::executor::{Executor, Link};
use firmware_sim::limits::{FIRMWARE_RX_BYTES, FIRMWARE_TX_BYTES, FIRMWARE_TX_FRAME_BYTES};
use firmware_sim::semihosting;
use firmware_sim::uart::Uart;
use selector_core::link::{encode_frame, FrameReceiver, McuMessage, Mode, Received};
use selector_core::Error;

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    semihosting::report_panic(info)
}

struct UartLink {
    uart: Uart,
    scratch: [u8; FIRMWARE_TX_BYTES],
    frame: [u8; FIRMWARE_TX_FRAME_BYTES],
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
static mut RECEIVER: FrameReceiver<FIRMWARE_RX_BYTES> = FrameReceiver::new();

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
    let mut link =
        UartLink { uart: Uart::init(), scratch: [0; FIRMWARE_TX_BYTES], frame: [0; FIRMWARE_TX_FRAME_BYTES] };

    let boot = executor.boot(board::image_slot());
    match boot.mode {
        Mode::Adaptive => semihosting::println(format_args!(
            "boot: selector image valid, dims {:?}, kind {}, {:?} execution on {:?} features",
            boot.dims, boot.kind, boot.profile.execution, boot.profile.features
        )),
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
            Received::Oversized => executor.frame_oversized(),
            Received::Frame(len) => executor.receive_frame(receiver.frame(len), &mut link, &clock),
        }
    }
}
