//! The errors of the hardware-in-the-loop layer, typed so that a caller can
//! tell a missing tool from a firmware that stopped answering.

use std::fmt;
use std::path::PathBuf;
use std::time::Duration;

use selector_core::link::ChunkPart;
use selector_core::Profile;

/// What went wrong between the host and the emulated MCU.
#[derive(Debug)]
pub enum HilError {
    /// A program this needs is not installed.
    MissingTool {
        /// The program.
        tool: String,
        /// How to get it.
        hint: &'static str,
    },
    /// A program could not be started.
    Spawn {
        /// The program.
        tool: String,
        /// Why.
        source: std::io::Error,
    },
    /// Reading or writing a file or pipe failed.
    Io {
        /// What was being done.
        what: String,
        /// Why.
        source: std::io::Error,
    },
    /// The firmware build failed.
    Build {
        /// Cargo's stderr.
        stderr: String,
    },
    /// The build produced no binary of that name.
    NoBinary(PathBuf),
    /// A tool (objcopy, size) failed on a file.
    ToolFailed {
        /// The program.
        tool: &'static str,
        /// The file.
        file: PathBuf,
    },
    /// The firmware or the image does not fit its flash region.
    TooLarge {
        /// What.
        what: &'static str,
        /// Its size.
        bytes: usize,
        /// The region's size.
        limit: usize,
    },
    /// A message could not be encoded as a frame.
    Encode(selector_core::Error),
    /// The firmware did not report Boot and NeedChunk in time.
    BootTimeout(Duration),
    /// QEMU exited (while booting, or while a reply was awaited).
    QemuExited {
        /// What was going on.
        during: &'static str,
        /// The end of the firmware's console, if it wrote any.
        console_tail: String,
    },
    /// A request got no usable reply after all retransmissions.
    NoReply {
        /// The request, in a few words.
        request: String,
        /// Copies sent.
        tries: u32,
        /// Time spent.
        waited: Duration,
        /// Whether the firmware still answers a Sync, and with what.
        firmware: String,
        /// The link counters, formatted.
        link: String,
        /// The end of the firmware's console (a panic's message is there).
        console_tail: String,
    },
    /// The MCU refused a chunk.
    Rejected {
        /// The chunk.
        seq: u32,
        /// [`selector_core::Error::code`] of the cause.
        cause: u16,
        /// The array at fault.
        part: ChunkPart,
        /// The offending value's index (or the length received).
        index: u32,
    },
    /// The firmware runs its image in another profile (execution mode or
    /// feature set) than the caller was made for.
    ProfileMismatch {
        /// The profile the caller runs.
        expected: Profile,
        /// The profile the firmware reported at boot.
        found: Profile,
    },
    /// A reply that the protocol does not allow here.
    Unexpected(String),
}

impl fmt::Display for HilError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HilError::MissingTool { tool, hint } => write!(f, "{tool} not found: {hint}"),
            HilError::Spawn { tool, source } => write!(f, "cannot run {tool}: {source}"),
            HilError::Io { what, source } => write!(f, "{what}: {source}"),
            HilError::Build { stderr } => write!(f, "firmware build failed:\n{stderr}"),
            HilError::NoBinary(path) => write!(
                f,
                "no firmware ELF {}: build it with `cargo xtask firmware` (run from the repository root, or set \
                 {} to the folder of the ELF files)",
                path.display(),
                super::firmware::FIRMWARE_DIR_VAR
            ),
            HilError::ToolFailed { tool, file } => write!(
                f,
                "{tool} failed on {}: it is not a firmware ELF this project built. Rebuild it with `cargo xtask \
                 firmware`, or point {} at the folder that holds the built ELF files",
                file.display(),
                super::firmware::FIRMWARE_DIR_VAR
            ),
            HilError::TooLarge { what, bytes, limit } => {
                write!(f, "{what} is {bytes} bytes, more than the {limit} bytes of its flash region")
            }
            HilError::Encode(e) => write!(f, "cannot encode a link message: {e}"),
            HilError::BootTimeout(t) => {
                write!(f, "the firmware did not report Boot and NeedChunk within {} s", t.as_secs())
            }
            HilError::QemuExited { during, console_tail } => {
                write!(f, "QEMU exited {during}")?;
                if !console_tail.is_empty() {
                    write!(f, "; the firmware's console ends with:\n{console_tail}")?;
                }
                Ok(())
            }
            HilError::NoReply { request, tries, waited, firmware, link, console_tail } => {
                write!(
                    f,
                    "no reply from the MCU to {request} after {tries} tries in {:.1} s; {firmware}; link: {link}",
                    waited.as_secs_f64()
                )?;
                if !console_tail.is_empty() {
                    write!(f, "; the firmware's console ends with:\n{console_tail}")?;
                }
                Ok(())
            }
            HilError::Rejected { seq, cause, part, index } => {
                let what = match part {
                    ChunkPart::Features => "features",
                    ChunkPart::Actions => "actions",
                };
                write!(
                    f,
                    "the MCU rejected chunk {seq}: {} in its {what} (value {index})",
                    selector_core::Error::code_name(*cause)
                )
            }
            HilError::ProfileMismatch { expected, found } => write!(
                f,
                "the firmware runs its image with {:?} execution on {:?} features, not {:?} execution on {:?} \
                 features as expected",
                found.execution, found.features, expected.execution, expected.features
            ),
            HilError::Unexpected(what) => write!(f, "unexpected reply from the MCU: {what}"),
        }
    }
}

impl std::error::Error for HilError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            HilError::Spawn { source, .. } | HilError::Io { source, .. } => Some(source),
            HilError::Encode(e) => Some(e),
            _ => None,
        }
    }
}

/// Results of this layer.
pub type Result<T, E = HilError> = std::result::Result<T, E>;

/// Attaches what was being done to an I/O error.
pub(crate) fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> HilError {
    let what = what.into();
    move |source| HilError::Io { what, source }
}
