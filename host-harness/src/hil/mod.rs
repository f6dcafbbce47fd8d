//! Hardware in the loop: the chunk-executor firmware on an emulated Cortex-M4F
//! (QEMU mps2-an386), driven over its UART link.
//!
//! [`flash::build_flash_image`] lays out the binary one would flash (firmware
//! at 0, the `.ksel` image at its slot); [`Mcu`] boots it and speaks the
//! [`selector_core::link`] protocol, retransmitting on timeouts so that lost
//! or corrupted frames (see [`FaultInjection`]) only cost time.

mod ahead;
pub mod checks;
pub mod error;
pub mod fault;
pub mod firmware;
pub mod flash;
pub mod qemu;
pub mod replies;
pub mod report;

pub use error::HilError;
use fault::Fault;
pub use fault::FaultInjection;
pub use replies::{Arrival, ChunkReply, HostLinkStats, StepReply, Streamed, Target};

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use error::{io, Result};
use selector_core::link::{
    decode_frame, encode_frame, BootInfo, Counters, ExecutorConfig, FrameReceiver, HostMessage, McuMessage, Received,
    ACTION_DIM,
};
use selector_core::{Logits, Profile};

/// How to start QEMU.
#[derive(Debug, Clone)]
pub struct McuOptions {
    /// Exact instruction counting (`-icount shift=0`): 1 instruction = 1 ns.
    pub icount: bool,
    /// Link faults to inject.
    pub faults: FaultInjection,
    /// How long to wait for a reply before the first retransmission, plus
    /// [`LINK_TIME_PER_BYTE`] per byte of the request; each further copy waits
    /// twice as long, up to [`MAX_REPLY_WAIT`], so that a link that has slowed
    /// down is not flooded with copies that the replies must queue behind.
    pub reply_timeout: Duration,
    /// Retransmissions before giving up.
    pub max_retries: u32,
    /// Where the firmware's semihosting console goes (default: the flash
    /// binary's path with the extension `console.log`).
    pub console_log: Option<PathBuf>,
}

impl Default for McuOptions {
    fn default() -> Self {
        McuOptions {
            icount: true,
            faults: FaultInjection::default(),
            reply_timeout: Duration::from_millis(500),
            max_retries: 40,
            console_log: None,
        }
    }
}

/// The longest wait between two retransmissions (unless the first wait, for a
/// long frame, is longer). With the defaults, a request is given up after
/// about 2.5 minutes without a usable reply.
pub const MAX_REPLY_WAIT: Duration = Duration::from_secs(4);

/// Time allowed per frame byte on top of [`McuOptions::reply_timeout`]: a
/// link at 5 KB/s, under half of what QEMU carries on an idle machine.
pub const LINK_TIME_PER_BYTE: Duration = Duration::from_micros(200);

/// A running firmware instance.
pub struct Mcu {
    child: Child,
    console: PathBuf,
    stdin: ChildStdin,
    replies: Receiver<McuMessage>,
    stats: Arc<Mutex<HostLinkStats>>,
    rx_faults: (Arc<AtomicU64>, Arc<AtomicU64>),
    tx_fault: Fault,
    options: McuOptions,
    /// The last chunk the MCU accepted: only NeedChunk for the one after it
    /// answers a Tick (an older one is a stale copy).
    accepted: Option<u32>,
    /// What the firmware reported at boot.
    pub boot: BootInfo,
    scratch: Vec<u8>,
    frame: Vec<u8>,
}

/// Largest frame the host accepts from the MCU.
const HOST_RX_BYTES: usize = 4096;

impl Mcu {
    /// Boots `flash_bin` (see [`flash::build_flash_image`]) and waits for its
    /// Boot report and first NeedChunk.
    pub fn spawn(flash_bin: &Path, options: McuOptions) -> Result<Self> {
        if !flash_bin.exists() {
            return Err(HilError::Io {
                what: format!("flash image {}", flash_bin.display()),
                source: std::io::ErrorKind::NotFound.into(),
            });
        }
        let console = options.console_log.clone().unwrap_or_else(|| flash_bin.with_extension("console.log"));
        let qemu = qemu::Qemu {
            kernel: flash_bin.to_path_buf(),
            console: console.clone(),
            icount: options.icount,
            link: true,
        };
        let mut child = qemu
            .command()
            .spawn()
            .map_err(|source| HilError::Spawn { tool: format!("{} (run `cargo xtask setup`)", qemu::QEMU), source })?;
        let no_pipe = || HilError::Unexpected("QEMU started without its stdio pipes".into());
        let stdin = child.stdin.take().ok_or_else(no_pipe)?;
        let mut stdout = child.stdout.take().ok_or_else(no_pipe)?;

        let stats = Arc::new(Mutex::new(HostLinkStats::default()));
        let (tx, replies) = mpsc::channel();
        let reader_stats = Arc::clone(&stats);
        let mut rx_fault = Fault::new(options.faults, 0x5eed);
        let rx_faults = (Arc::clone(&rx_fault.dropped), Arc::clone(&rx_fault.corrupted));
        std::thread::spawn(move || {
            let mut receiver = Box::new(FrameReceiver::<HOST_RX_BYTES>::new());
            let mut buf = [0u8; 4096];
            let mut current = Vec::new();
            while let Ok(n) = stdout.read(&mut buf) {
                if n == 0 {
                    break;
                }
                for &byte in &buf[..n] {
                    current.push(byte);
                    if byte != 0 {
                        continue;
                    }
                    // A whole frame: pass it through the fault injector, then decode.
                    let Some(frame) = rx_fault.apply(std::mem::take(&mut current)) else { continue };
                    for &b in &frame {
                        match receiver.push(b) {
                            Received::Pending => {}
                            Received::Oversized => reader_stats.lock().map(|mut s| s.frames_bad += 1).unwrap_or(()),
                            Received::Frame(len) => match decode_frame::<McuMessage>(receiver.frame(len)) {
                                Ok(m) => {
                                    if let Ok(mut s) = reader_stats.lock() {
                                        s.frames_ok += 1;
                                    }
                                    if tx.send(m).is_err() {
                                        return;
                                    }
                                }
                                Err(_) => {
                                    if let Ok(mut s) = reader_stats.lock() {
                                        s.frames_bad += 1;
                                    }
                                }
                            },
                        }
                    }
                }
            }
        });

        let tx_fault = Fault::new(options.faults, 0xfeed);
        let placeholder = BootInfo {
            mode: selector_core::link::Mode::Fallback,
            kind: 255,
            dims: [0; 4],
            image_error: 0,
            chunk_len: 0,
            profile: Profile::PAPER,
        };
        let mut mcu = Mcu {
            child,
            console,
            stdin,
            replies,
            stats,
            rx_faults,
            tx_fault,
            options,
            accepted: None,
            boot: placeholder,
            scratch: vec![0; 1 << 16],
            frame: vec![0; (1 << 16) + 1024],
        };
        mcu.boot = mcu.await_boot()?;
        Ok(mcu)
    }

    fn await_boot(&mut self) -> Result<BootInfo> {
        const BOOT_WAIT: Duration = Duration::from_secs(30);
        let mut boot = None;
        let mut need = false;
        let deadline = Instant::now() + BOOT_WAIT;
        while !(boot.is_some() && need) {
            if Instant::now() > deadline {
                return Err(HilError::BootTimeout(BOOT_WAIT));
            }
            match self.replies.recv_timeout(self.options.reply_timeout) {
                Ok(McuMessage::Boot(info)) => boot = Some(info),
                Ok(McuMessage::NeedChunk { seq: 0 }) => need = true,
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => {
                    self.send(&HostMessage::Sync)?;
                }
                Err(RecvTimeoutError::Disconnected) => return Err(self.exited("during boot")),
            }
        }
        boot.ok_or_else(|| HilError::Unexpected("no Boot report".into()))
    }

    /// The error for QEMU having exited, with the end of the console (where
    /// a firmware panic's message is).
    fn exited(&mut self, during: &'static str) -> HilError {
        let _ = self.child.wait();
        HilError::QemuExited { during, console_tail: qemu::console_tail(&self.console, 8) }
    }

    /// The firmware's semihosting console so far.
    pub fn console(&self) -> String {
        std::fs::read_to_string(&self.console).unwrap_or_default()
    }

    /// Sends one frame; returns its length in bytes.
    fn send(&mut self, message: &HostMessage<'_>) -> Result<usize> {
        let frame = encode_frame(message, &mut self.scratch, &mut self.frame).map_err(HilError::Encode)?;
        let len = frame.len();
        if let Some(frame) = self.tx_fault.apply(frame.to_vec()) {
            self.stdin.write_all(&frame).map_err(io("writing to the MCU link"))?;
            self.stdin.flush().map_err(io("writing to the MCU link"))?;
        }
        Ok(len)
    }

    /// Sends `request` until `pick` accepts a reply; retransmits on timeouts.
    fn exchange<T>(&mut self, request: &HostMessage<'_>, mut pick: impl FnMut(McuMessage) -> Option<T>) -> Result<T> {
        let len = self.send(request)?;
        let started = Instant::now();
        let mut retries = 0;
        // QEMU's UART takes the frame one byte at a time (about 12 KB/s on an
        // idle machine), so a Chunk needs longer than a Tick before a copy is due.
        let mut wait = self.options.reply_timeout + LINK_TIME_PER_BYTE * len as u32;
        loop {
            match self.replies.recv_timeout(wait) {
                Ok(m) => {
                    if let Some(v) = pick(m) {
                        return Ok(v);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    retries += 1;
                    if retries > self.options.max_retries {
                        return Err(self.no_reply(request, retries, started.elapsed()));
                    }
                    if let Ok(mut s) = self.stats.lock() {
                        s.retransmissions += 1;
                    }
                    wait = (wait * 2).min(MAX_REPLY_WAIT.max(wait));
                    self.send(request)?;
                }
                Err(RecvTimeoutError::Disconnected) => return Err(self.exited("while a reply was awaited")),
            }
        }
    }

    /// The error for a request that got no usable reply: says whether the
    /// firmware still answers a Sync (then it is out of step with the host)
    /// or is silent (QEMU stalled or the firmware hung), with the link counts.
    fn no_reply(&mut self, request: &HostMessage<'_>, tries: u32, waited: Duration) -> HilError {
        let asked = match request {
            HostMessage::Chunk { seq, .. } => format!("Chunk {{ seq: {seq} }}"),
            other => format!("{other:?}"),
        };
        let mut heard = Vec::new();
        if self.send(&HostMessage::Sync).is_ok() {
            while let Ok(m) = self.replies.recv_timeout(Duration::from_secs(2)) {
                heard.push(summary(&m));
                if heard.len() == 4 {
                    break;
                }
            }
        }
        let firmware = match self.child.try_wait() {
            Ok(Some(status)) => format!("QEMU has exited ({status})"),
            _ if heard.is_empty() => "the firmware is silent even to a Sync".to_string(),
            _ => format!("the firmware answers a Sync with {}, so it is out of step with the host", heard.join(", ")),
        };
        HilError::NoReply {
            request: asked,
            tries,
            waited,
            firmware,
            link: format!("{:?}", self.link_stats()),
            console_tail: qemu::console_tail(&self.console, 8),
        }
    }

    /// The profile the firmware runs (its image's, or the paper's in fallback).
    pub fn profile(&self) -> Profile {
        self.boot.profile
    }

    /// Refuses a firmware whose image runs in another profile than `expected`
    /// (say an ensembled image, where the caller runs plain execution).
    ///
    /// # Errors
    /// [`HilError::ProfileMismatch`].
    pub fn expect_profile(&self, expected: Profile) -> Result<()> {
        let found = self.profile();
        if found != expected {
            return Err(HilError::ProfileMismatch { expected, found });
        }
        Ok(())
    }

    /// Sends chunk `seq` and returns the decision and first target.
    /// `features` has the encoder's values ([`BootInfo::encoder_dim`]: D,
    /// less the chunk features a chunk-feature image computes on the MCU),
    /// `actions` K x 14. `first_of_episode` marks an episode's first chunk:
    /// an ensembled image then forgets the chunks it buffered.
    pub fn chunk(
        &mut self,
        seq: u32,
        first_of_episode: bool,
        features: &[f32],
        actions: &[[f32; ACTION_DIM]],
    ) -> Result<ChunkReply> {
        let (features, actions) = (le_bytes(features), le_bytes(actions.iter().flatten()));
        let request = HostMessage::Chunk { seq, first_of_episode, features: &features, actions: &actions };
        let mut decision: Option<(u8, u16, Logits, u32)> = None;
        type Refusal = (u16, selector_core::link::ChunkPart, u32);
        let reply = self.exchange(&request, |m| match m {
            McuMessage::Decision { seq: s, index, k, logits, ticks } if s == seq => {
                decision = Some((index, k, logits, ticks));
                None
            }
            McuMessage::Target { seq: s, index, step, q } if s == seq && index == 0 => {
                decision.clone().map(|(index, k, logits, ticks)| {
                    Ok(ChunkReply { index, k, logits, ticks, target: Target { seq: s, index: 0, step, q } })
                })
            }
            McuMessage::Rejected { seq: s, error, part, index } if s == seq => {
                Some(Err::<ChunkReply, Refusal>((error, part, index)))
            }
            _ => None,
        })?;
        let reply = reply.map_err(|(cause, part, index)| HilError::Rejected { seq, cause, part, index })?;
        self.accepted = Some(seq);
        Ok(reply)
    }

    fn step_reply(&mut self, request: HostMessage<'_>, after: u32) -> Result<StepReply> {
        let next = after.wrapping_add(1);
        let is_tick = matches!(request, HostMessage::Tick { .. });
        let wanted = self.accepted.map(|seq| seq.wrapping_add(1));
        self.exchange(&request, |m| match m {
            McuMessage::Target { seq, index, step, q } if step == next => {
                Some(StepReply::Target(Target { seq, index, step, q }))
            }
            McuMessage::Starved { seq, index, step, q } if step == next => {
                Some(StepReply::Starved(Target { seq, index, step, q }))
            }
            McuMessage::NeedChunk { seq } if is_tick && Some(seq) == wanted => Some(StepReply::NeedChunk(seq)),
            _ => None,
        })
    }

    /// Reports that target `step` was executed; returns the next target or NeedChunk.
    pub fn tick(&mut self, step: u32) -> Result<StepReply> {
        self.step_reply(HostMessage::Tick { step, joints: &[] }, step)
    }

    /// [`Mcu::tick`] with the joints measured after the step, which the
    /// firmware's stale-plan trigger reads (when configured).
    pub fn tick_measured(&mut self, step: u32, joints: &[f32; ACTION_DIM]) -> Result<StepReply> {
        self.step_reply(HostMessage::Tick { step, joints: &le_bytes(joints) }, step)
    }

    /// Sets how the firmware runs chunks from the next one on (a k' cap,
    /// ensembled execution without an image, the stale-plan trigger).
    ///
    /// # Errors
    /// No reply, or the firmware refused the configuration (its error code).
    pub fn configure(&mut self, config: ExecutorConfig) -> Result<()> {
        let (in_force, error) = self.exchange(&HostMessage::Configure(config), |m| match m {
            McuMessage::Configured { config, error } => Some((config, error)),
            _ => None,
        })?;
        if error != 0 || in_force != config {
            return Err(HilError::Unexpected(format!(
                "the firmware refused {config:?} ({}); it runs {in_force:?}",
                selector_core::Error::code_name(error)
            )));
        }
        Ok(())
    }

    /// Ticks the current chunk's targets, from `step` on, until the MCU asks
    /// for the next chunk; returns how many Ticks that took.
    pub fn finish_chunk(&mut self, mut step: u32) -> Result<usize> {
        let mut ticks = 0;
        loop {
            ticks += 1;
            match self.tick(step)? {
                StepReply::Target(t) => step = t.step,
                StepReply::NeedChunk(_) => return Ok(ticks),
                other => return Err(HilError::Unexpected(format!("{other:?} to a Tick"))),
            }
        }
    }

    /// Reports that no chunk will arrive in time for the step after `step`.
    pub fn late(&mut self, step: u32) -> Result<StepReply> {
        self.step_reply(HostMessage::Late { step }, step)
    }

    /// The firmware's counters.
    pub fn report(&mut self) -> Result<Counters> {
        self.exchange(&HostMessage::Report, |m| match m {
            McuMessage::Report(c) => Some(c),
            _ => None,
        })
    }

    /// Host-side link statistics.
    pub fn link_stats(&self) -> HostLinkStats {
        // A poisoned lock only means the reader thread died; its counts still stand.
        let mut s = *self.stats.lock().unwrap_or_else(|p| p.into_inner());
        s.tx_dropped = self.tx_fault.dropped.load(Ordering::Relaxed);
        s.tx_corrupted = self.tx_fault.corrupted.load(Ordering::Relaxed);
        s.rx_dropped = self.rx_faults.0.load(Ordering::Relaxed);
        s.rx_corrupted = self.rx_faults.1.load(Ordering::Relaxed);
        s
    }
}

/// Floats as the link carries them: little-endian bytes.
pub fn le_bytes<'a>(values: impl IntoIterator<Item = &'a f32>) -> Vec<u8> {
    values.into_iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A reply in a few words (a Target without its 14 joint values).
fn summary(m: &McuMessage) -> String {
    match m {
        McuMessage::Target { seq, index, step, .. } => format!("Target {{ seq: {seq}, index: {index}, step: {step} }}"),
        McuMessage::Starved { seq, index, step, .. } => {
            format!("Starved {{ seq: {seq}, index: {index}, step: {step} }}")
        }
        McuMessage::Decision { seq, index, k, .. } => format!("Decision {{ seq: {seq}, index: {index}, k: {k} }}"),
        other => format!("{other:?}"),
    }
}

impl Drop for Mcu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
