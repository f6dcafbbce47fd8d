//! `mcu`: the Cortex-M4F firmware tools.
//!
//! * `mcu smoke`: build the firmware and boot its smoke image under QEMU.
//! * `mcu flash-image --weights FILE.ksel --out FILE.bin`: the binary one would
//!   flash, firmware at 0 and the image at its slot (omit `--weights` for an
//!   empty slot, which boots in fallback mode).
//! * `mcu report [--out target/firmware.json]`: bit-exactness, memory and
//!   instruction counts (see `host_harness::hil::report`).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use host_harness::hil::{firmware, flash};

#[derive(Parser)]
#[command(name = "mcu", about = "Cortex-M4F firmware tools (QEMU mps2-an386)")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Build the firmware and boot its smoke image under QEMU.
    Smoke,
    /// Write the flashable binary: firmware at 0, selector image at its slot.
    FlashImage {
        /// The `.ksel` selector image (omit for an empty slot).
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Output binary.
        #[arg(long)]
        out: PathBuf,
        /// Replace an existing `--out`.
        #[arg(long)]
        replace: bool,
    },
    /// Measure the firmware and write the report JSON and README table.
    Report {
        /// Where the JSON goes (the Markdown table goes beside it, `.md`).
        #[arg(long, default_value = "target/firmware.json")]
        out: PathBuf,
        /// Replace existing report files outside target/.
        #[arg(long)]
        replace: bool,
        /// Feature vectors per bit-exactness check.
        #[arg(long, default_value_t = 1000)]
        vectors: usize,
    },
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        eprintln!("mcu: error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Cmd::Smoke => {
            let elf = firmware::elf("smoke")?;
            let run = firmware::run_qemu(&elf, &[], Duration::from_secs(60))?;
            print!("{}", run.console);
            if run.code != Some(0) {
                bail!("firmware exited with {:?}: {}{}", run.code, run.console, run.stderr);
            }
            println!("mcu: {} booted on qemu mps2-an386 and exited cleanly", elf.display());
            Ok(())
        }
        Cmd::FlashImage { weights, out, replace } => {
            let output = guarded_io::Output::file(&out).replace(replace).open()?;
            let image = match &weights {
                Some(path) => {
                    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
                    let aligned = selector_core::encode::AlignedImage::from_bytes(&bytes);
                    selector_core::image::decode(aligned.as_bytes(), usize::MAX, usize::MAX)
                        .map_err(|e| anyhow::anyhow!("{} is not a valid selector image: {e}", path.display()))?;
                    Some(bytes)
                }
                None => None,
            };
            let elf = firmware::elf("firmware-sim")?;
            let bytes = flash::build_flash_image(&elf, image.as_deref())?;
            output.write(&bytes)?;
            println!("mcu: wrote {} ({} bytes; image at {:#x})", out.display(), bytes.len(), flash::IMAGE_SLOT_OFFSET);
            Ok(())
        }
        Cmd::Report { out, vectors, replace } => {
            host_harness::hil::report::write(&out, vectors, host_harness::commands::replaces(replace, &out))
        }
    }
}
