//! Small helpers on packed RGB frames (3 bytes per pixel, row major).

use std::path::Path;

use anyhow::{ensure, Context, Result};
use mujoco_rs::renderer::png;

/// Whether an RGB pixel is strongly red: `r > 150` and red more than twice
/// both green and blue. The ALOHA cube and peg (`rgba="1 0 0 1"`) pass; the
/// grey table, the black and grey arms and the blue socket do not.
pub fn is_strongly_red(pixel: [u8; 3]) -> bool {
    let [r, g, b] = pixel.map(u16::from);
    r > 150 && r > 2 * g && r > 2 * b
}

/// Number of strongly red pixels (see [`is_strongly_red`]) in a packed RGB frame.
pub fn count_strongly_red(rgb: &[u8]) -> usize {
    rgb.chunks_exact(3).filter(|p| is_strongly_red([p[0], p[1], p[2]])).count()
}

/// Whether every pixel of a packed RGB frame has the same colour (an empty
/// frame counts as uniform). A blank or black render is uniform.
pub fn is_uniform(rgb: &[u8]) -> bool {
    let mut pixels = rgb.chunks_exact(3);
    match pixels.next() {
        Some(first) => pixels.all(|p| p == first),
        None => true,
    }
}

/// Writes a packed RGB frame of `height` x `width` pixels as an 8-bit PNG.
///
/// # Errors
/// Fails when the buffer size does not match or the file cannot be written.
pub fn write_png(path: &Path, rgb: &[u8], height: usize, width: usize) -> Result<()> {
    ensure!(
        rgb.len() == height * width * 3,
        "an RGB frame of {height}x{width} needs {} bytes, got {}",
        height * width * 3,
        rgb.len()
    );
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().context("PNG header")?;
    writer.write_image_data(rgb).context("PNG data")?;
    writer.finish().context("PNG end")?;
    // The command checked `path` before its work (see `render`, `replay`).
    guarded_io::Output::file(path).continues().open()?.write(&bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn red_classifier() {
        assert!(is_strongly_red([200, 30, 30]));
        assert!(!is_strongly_red([150, 0, 0]), "too dark");
        assert!(!is_strongly_red([200, 120, 30]), "orange");
        assert!(!is_strongly_red([255, 255, 255]), "white");
        assert_eq!(count_strongly_red(&[255, 0, 0, 0, 0, 0, 220, 10, 100]), 2);
    }

    #[test]
    fn uniform_frames() {
        assert!(is_uniform(&[0; 30]));
        assert!(!is_uniform(&[0, 0, 0, 0, 0, 1]));
    }
}

/// Writes packed RGB frames of `height` x `width` pixels as an animated GIF
/// that loops forever, showing each frame for `delay_ms` (GIF stores
/// hundredths of a second, so the delay is rounded to 10 ms, at least 10).
/// Each frame gets its own 256-colour palette.
///
/// # Errors
/// Fails when a frame's size does not match, there are no frames, the image
/// is too large for GIF (65535 pixels a side) or the file cannot be written.
pub fn write_gif(path: &Path, frames: &[&[u8]], height: usize, width: usize, delay_ms: u32) -> Result<()> {
    ensure!(!frames.is_empty(), "a GIF needs at least one frame");
    let (w, h) = (u16::try_from(width), u16::try_from(height));
    let (Ok(w), Ok(h)) = (w, h) else { anyhow::bail!("{height}x{width} is too large for a GIF") };
    let mut bytes = Vec::new();
    let mut encoder = gif::Encoder::new(&mut bytes, w, h, &[]).context("GIF header")?;
    encoder.set_repeat(gif::Repeat::Infinite).context("GIF loop extension")?;
    let delay = u16::try_from((delay_ms / 10).max(1)).unwrap_or(u16::MAX);
    for (i, rgb) in frames.iter().enumerate() {
        ensure!(
            rgb.len() == height * width * 3,
            "frame {i}: an RGB frame of {height}x{width} needs {} bytes, got {}",
            height * width * 3,
            rgb.len()
        );
        // Speed 10: NeuQuant's usual quality/speed trade-off.
        let mut frame = gif::Frame::from_rgb_speed(w, h, rgb, 10);
        frame.delay = delay;
        encoder.write_frame(&frame).with_context(|| format!("GIF frame {i}"))?;
    }
    drop(encoder);
    guarded_io::Output::file(path).continues().open()?.write(&bytes)
}
