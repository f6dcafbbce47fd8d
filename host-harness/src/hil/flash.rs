//! The single binary one would flash: firmware at 0, selector image at its slot.
// direct-writes: removes objcopy's scratch binary in the system temp dir, named by process id

use std::path::Path;
use std::process::Command;

use super::error::{io, HilError, Result};

/// Flash offset of the selector image slot (see firmware-sim/memory.x).
pub const IMAGE_SLOT_OFFSET: usize = 0x0004_0000;
/// Size of the slot: the rest of the board's 4 MiB SSRAM1.
pub const IMAGE_SLOT_BYTES: usize = 0x0040_0000 - IMAGE_SLOT_OFFSET;

/// Converts the firmware ELF to a raw binary and appends `image` (a `.ksel`,
/// or nothing for an empty slot) at [`IMAGE_SLOT_OFFSET`].
pub fn build_flash_image(firmware_elf: &Path, image: Option<&[u8]>) -> Result<Vec<u8>> {
    let tmp = std::env::temp_dir().join(format!("fw-{}-{}.bin", std::process::id(), rand_suffix()));
    const OBJCOPY: &str = "arm-none-eabi-objcopy";
    let status = Command::new(OBJCOPY)
        .args(["-O", "binary"])
        .arg(firmware_elf)
        .arg(&tmp)
        .status()
        .map_err(|_| HilError::MissingTool { tool: OBJCOPY.into(), hint: "run `cargo xtask setup`" })?;
    if !status.success() {
        return Err(HilError::ToolFailed { tool: OBJCOPY, file: firmware_elf.to_path_buf() });
    }
    let mut bytes = std::fs::read(&tmp).map_err(io(format!("reading {}", tmp.display())))?;
    let _ = std::fs::remove_file(&tmp);
    if bytes.len() > IMAGE_SLOT_OFFSET {
        return Err(HilError::TooLarge { what: "the firmware", bytes: bytes.len(), limit: IMAGE_SLOT_OFFSET });
    }
    bytes.resize(IMAGE_SLOT_OFFSET, 0);
    if let Some(image) = image {
        if image.len() > IMAGE_SLOT_BYTES {
            return Err(HilError::TooLarge { what: "the selector image", bytes: image.len(), limit: IMAGE_SLOT_BYTES });
        }
        bytes.extend_from_slice(image);
    }
    Ok(bytes)
}

fn rand_suffix() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.subsec_nanos() as u64).unwrap_or(0)
}
