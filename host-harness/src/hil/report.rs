//! `mcu report`: what the firmware costs and whether it agrees with the host.
//!
//! Writes `results/firmware.json` and `results/firmware.md` (the README table):
//! bit-exact counts per image kind, flash and RAM use from the ELF, the painted
//! stack's high-water mark, MACs and instructions per decision. Instructions
//! are exact: QEMU runs with `-icount shift=0` (1 instruction = 1 ns) and
//! SysTick counts at 25 MHz, so one tick is
//! [`selector_core::limits::INSTRUCTIONS_PER_TICK`] instructions.

use std::path::Path;
use std::process::Command;

use anyhow::{bail, Context, Result};
use selector_core::image::{Header, Layout};
use selector_core::{limits, Kind};
use serde_json::json;

use super::checks::{bit_exact, ensembled_stack, BitExact};
use super::firmware;

/// Instructions per SysTick tick (25 MHz core clock, 1 instruction per ns).
pub const INSTRUCTIONS_PER_TICK: f64 = limits::INSTRUCTIONS_PER_TICK as f64;

/// Receive buffer in the firmware (a static).
const RX_BUFFER_BYTES: u64 = limits::FIRMWARE_RX_BYTES as u64;
/// Transmit buffers on the firmware's stack (scratch plus frame).
const TX_BUFFER_BYTES: u64 = (limits::FIRMWARE_TX_BYTES + limits::FIRMWARE_TX_FRAME_BYTES) as u64;

/// Bytes of a paper-size (D 1536, H 512, the paper's candidates) f32 image
/// with normalisation, from the format's layout.
pub fn paper_f32_image_bytes() -> Result<usize> {
    let header = Header {
        kind: Kind::F32,
        input_dim: limits::PAPER_INPUT_DIM,
        hidden_dim: limits::PAPER_HIDDEN_DIM,
        chunk_len: limits::PAPER_CHUNK_LEN,
        candidates: limits::PAPER_CANDIDATES.iter().copied().collect(),
        normalization: true,
        activation_scales: [0.0; limits::NUM_LAYERS],
        profile: selector_core::Profile::PAPER,
        provenance: None,
    };
    let mut head = [0u8; selector_core::image::MAX_HEADER_LEN];
    let header_len = selector_core::image::write_header(&header.to_body()?, &mut head)?;
    Ok(Layout::new(&header, header_len)?.image_len())
}

/// One measured configuration.
struct Measured {
    name: &'static str,
    kind: Kind,
    d: usize,
    h: usize,
    result: BitExact,
}

impl Measured {
    fn instructions(&self) -> f64 {
        self.result.mean_ticks * INSTRUCTIONS_PER_TICK
    }
    fn per_mac(&self) -> f64 {
        self.instructions() / self.result.macs as f64
    }
}

/// ELF section sizes by name, from `arm-none-eabi-size -A`.
fn section_sizes(elf: &Path) -> Result<Vec<(String, u64)>> {
    let out = Command::new("arm-none-eabi-size").arg("-A").arg(elf).output().context("running arm-none-eabi-size")?;
    if !out.status.success() {
        bail!("arm-none-eabi-size failed on {}", elf.display());
    }
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let name = f.next()?.to_string();
            let size = f.next()?.parse().ok()?;
            name.starts_with('.').then_some((name, size))
        })
        .collect())
}

/// Runs every configuration's vectors through QEMU: the measurements, and
/// the stack high-water of the ensembled chunk-feature path.
fn measure(vectors: usize) -> Result<(Vec<Measured>, u64)> {
    // The other path of the executor (chunk features, ensembled targets) has
    // its own stack depth; the RAM figure takes the deeper of the two. First,
    // as it is short.
    let mut stack_ensembled = 0u64;
    for (i, kind) in [Kind::F32, Kind::Q8].into_iter().enumerate() {
        eprintln!(
            "mcu report: ensembled chunk-feature {kind:?} image (D = 768 + 18, H = 256): 4 chunks, for the stack"
        );
        let stack = ensembled_stack(kind, 768, 256, 4, 0xe5e + i as u64)?;
        eprintln!("  stack high-water {stack} B");
        stack_ensembled = stack_ensembled.max(stack as u64);
    }

    // The CPU-preset size (d_model 256 -> D = 768, H = 256), the paper size in
    // q8, and the largest f32 image that fits the 3.75 MiB slot (H = 384).
    let plan: [(&'static str, Kind, usize, usize, usize); 4] = [
        ("cpu_f32", Kind::F32, 768, 256, vectors),
        ("cpu_q8", Kind::Q8, 768, 256, vectors),
        ("paper_q8", Kind::Q8, 1536, 512, 100),
        ("largest_f32", Kind::F32, 1536, 384, 100),
    ];
    let mut measured = Vec::new();
    for (i, (name, kind, d, h, n)) in plan.into_iter().enumerate() {
        eprintln!("mcu report: {name} ({kind:?}, D = {d}, H = {h}): {n} vectors through QEMU");
        let result = bit_exact(kind, d, h, n, 0x5eed + i as u64)?;
        eprintln!("  {result:?}");
        measured.push(Measured { name, kind, d, h, result });
    }
    Ok((measured, stack_ensembled))
}

/// The Markdown table and memory line of the report.
#[allow(clippy::too_many_arguments)]
fn markdown(
    measured: &[Measured],
    code: u64,
    data: u64,
    ram_static: u64,
    stack: u64,
    stack_plain: u64,
    stack_ensembled: u64,
    ram_excluding_buffers: u64,
) -> String {
    let mut md = String::from("| configuration | kind | D x H | MACs | instructions / decision | instructions / MAC | image bytes | bit-exact |\n|---|---|---|---|---|---|---|---|\n");
    for m in measured {
        md += &format!(
            "| {} | {:?} | {} x {} | {} | {:.0} | {:.2} | {} | {}/{} |\n",
            m.name,
            m.kind,
            m.d,
            m.h,
            m.result.macs,
            m.instructions(),
            m.per_mac(),
            m.result.image_bytes,
            m.result.vectors - m.result.mismatches,
            m.result.vectors
        );
    }
    md += &format!(
        "\nFlash: code {code} B (+{data} B .data image). RAM: static {ram_static} B (incl. {RX_BUFFER_BYTES} B receive buffer), stack high-water {stack} B ({stack_plain} B plain, {stack_ensembled} B ensembled on chunk features), {ram_excluding_buffers} B excluding message buffers.\n"
    );
    md
}

/// Runs every measurement and writes `out` (JSON) and the Markdown table beside it.
pub fn write(out: &Path, vectors: usize, replace: bool) -> Result<()> {
    let md_name = out.with_extension("md").file_name().context("--out names no file")?.to_string_lossy().to_string();
    let output = guarded_io::Output::file(out).replace(replace).side(&md_name).open()?;
    let elf = firmware::elf("firmware-sim")?;
    let sections = section_sizes(&elf)?;
    let size_of =
        |names: &[&str]| -> u64 { sections.iter().filter(|(n, _)| names.contains(&n.as_str())).map(|(_, s)| s).sum() };
    let code = size_of(&[".vector_table", ".text", ".rodata"]);
    let data = size_of(&[".data"]);
    let bss = size_of(&[".bss", ".uninit"]);

    let (measured, stack_ensembled) = measure(vectors)?;
    let stack_plain = measured.iter().map(|m| m.result.stack_high_water).max().unwrap_or(0) as u64;
    let stack = stack_plain.max(stack_ensembled);
    let ram_static = data + bss;
    let ram_excluding_buffers = (ram_static + stack).saturating_sub(RX_BUFFER_BYTES + TX_BUFFER_BYTES);

    let sum_kind = |kind: Kind| -> (usize, usize) {
        measured
            .iter()
            .filter(|m| m.kind == kind)
            .fold((0, 0), |(v, mm), m| (v + m.result.vectors, mm + m.result.mismatches))
    };
    let (f32_vectors, f32_mismatches) = sum_kind(Kind::F32);
    let (q8_vectors, q8_mismatches) = sum_kind(Kind::Q8);
    let by_name = |n: &str| measured.iter().find(|m| m.name == n);
    let paper_q8 = by_name("paper_q8").map(Measured::per_mac).unwrap_or(f64::NAN);
    let cpu_f32 = by_name("cpu_f32").map(Measured::per_mac).unwrap_or(f64::NAN);
    let largest_f32 = by_name("largest_f32").map(Measured::per_mac).unwrap_or(f64::NAN);
    let paper_q8_image = by_name("paper_q8").map(|m| m.result.image_bytes).unwrap_or(0);
    let paper_f32_image = paper_f32_image_bytes()?;
    let slot = super::flash::IMAGE_SLOT_BYTES;
    let paper_f32_fits = paper_f32_image <= slot;
    let paper_f32_note = format!(
        "the paper-size f32 image ({:.2} MB) {} the {:.2} MiB slot of the board's 4 MiB flash; largest_f32 (H = 384) is the largest that fits",
        paper_f32_image as f64 / 1e6,
        if paper_f32_fits { "fits" } else { "exceeds" },
        slot as f64 / (1024.0 * 1024.0),
    );

    let mut per_mac = serde_json::Map::new();
    let mut per_decision = serde_json::Map::new();
    let mut macs = serde_json::Map::new();
    let mut images = serde_json::Map::new();
    for m in &measured {
        per_mac.insert(m.name.into(), json!(m.per_mac()));
        per_decision.insert(m.name.into(), json!(m.instructions()));
        macs.insert(m.name.into(), json!(m.result.macs));
        images.insert(m.name.into(), json!({ "bytes": m.result.image_bytes, "input_dim": m.d, "hidden_dim": m.h }));
    }
    let report = json!({
        "board": "qemu-system-arm -machine mps2-an386 -cpu cortex-m4 (Cortex-M4F, 25 MHz), -icount shift=0",
        "bit_exact": {
            "f32": { "vectors": f32_vectors, "mismatches": f32_mismatches },
            "q8": { "vectors": q8_vectors, "mismatches": q8_mismatches },
        },
        "flash_bytes": { "code": code, "data_init": data, "image_slot": super::flash::IMAGE_SLOT_BYTES, "images": images },
        "ram_bytes": {
            "static": ram_static,
            "rx_buffer": RX_BUFFER_BYTES,
            "tx_buffers_on_stack": TX_BUFFER_BYTES,
            "stack_high_water": stack,
            "stack_high_water_plain": stack_plain,
            "stack_high_water_ensembled_chunk_features": stack_ensembled,
            "excluding_message_buffers": ram_excluding_buffers,
        },
        "macs_per_decision": macs,
        "instructions_per_decision": per_decision,
        "instructions_per_mac": per_mac,
        "paper_f32_fits": paper_f32_fits,
        "paper_f32_image_bytes": paper_f32_image,
        "paper_f32_note": paper_f32_note,
        "targets": {
            "paper_q8_instructions_per_mac_le_1_0": paper_q8 <= 1.0,
            "f32_instructions_per_mac_le_2_5": cpu_f32 <= 2.5 && largest_f32 <= 2.5,
            "paper_q8_image_le_1_4_mb": paper_q8_image as f64 <= 1.4e6,
            "ram_excluding_buffers_le_64_kib": ram_excluding_buffers <= 64 * 1024,
        },
    });
    output.write_json(&report)?;

    let md = markdown(&measured, code, data, ram_static, stack, stack_plain, stack_ensembled, ram_excluding_buffers);
    output.write_side(&output.side(&md_name)?, md.as_bytes())?;
    print!("{md}");
    println!("mcu report: wrote {} and {}", out.display(), out.with_extension("md").display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use selector_core::testkit::{encode, random_params, Rng};

    /// The computed paper-size f32 length is that of a real encoded image,
    /// and it does not fit the slot (so `paper_f32_fits` is false).
    #[test]
    fn the_paper_f32_image_length_is_computed_from_the_layout() {
        let mut rng = Rng(3);
        let params = random_params(
            &mut rng,
            limits::PAPER_INPUT_DIM,
            limits::PAPER_HIDDEN_DIM,
            &limits::PAPER_CANDIDATES,
            limits::PAPER_CHUNK_LEN,
        );
        let image = encode(&params, Kind::F32, &[]);
        assert_eq!(paper_f32_image_bytes().unwrap(), image.as_bytes().len());
        assert!(paper_f32_image_bytes().unwrap() > super::super::flash::IMAGE_SLOT_BYTES);
    }
}
