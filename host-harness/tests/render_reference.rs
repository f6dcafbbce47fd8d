//! The as-shipped renderer (shadows, 4x MSAA, 480x640 `top`) draws the same
//! pixels as gym-aloha 0.1.5, byte for byte, on the GL driver the reference
//! frames were made with (`cargo xtask render-reference`, fixtures in
//! tests/fixtures/render). On another driver the test says so and skips.

use std::path::{Path, PathBuf};

use host_harness::sim::env::{AlohaEnv, EnvConfig, RenderSettings};
use host_harness::sim::task::Task;
use serde::Deserialize;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/render")
}

#[derive(Deserialize)]
struct Frame {
    name: String,
    task: String,
    objects: Vec<f64>,
    steps: usize,
    gripper: f64,
}

#[derive(Deserialize)]
struct Poses {
    frames: Vec<Frame>,
}

/// The GL strings of the machine that made the frames.
#[derive(Deserialize)]
struct Renderer {
    renderer: String,
    version: String,
}

/// The Mesa version in a GL version string (`4.5 (Compatibility Profile) Mesa 22.3.6`).
fn mesa_version(gl_version: &str) -> Option<&str> {
    gl_version.split("Mesa ").nth(1).map(|v| v.split_whitespace().next().unwrap_or(v))
}

/// Why this machine's GL driver may differ from the reference's, or `None`
/// when it is the same: Mesa's llvmpipe (no GPU device node), the same Mesa
/// release (Debian's libgl1-mesa-dri), the same vector width.
fn driver_difference(reference: &Renderer) -> Option<String> {
    if !reference.renderer.starts_with("llvmpipe") {
        return Some(format!("the reference frames were drawn by {:?}, not llvmpipe", reference.renderer));
    }
    if std::fs::read_dir("/dev/dri").is_ok_and(|mut d| d.next().is_some()) {
        return Some("this machine has a GPU device (/dev/dri): EGL may not use llvmpipe".into());
    }
    let dpkg = std::process::Command::new("dpkg-query").args(["-W", "-f", "${Version}", "libgl1-mesa-dri"]).output();
    let installed = match dpkg {
        Ok(out) if out.status.success() => String::from_utf8_lossy(&out.stdout).to_string(),
        _ => return Some("libgl1-mesa-dri's version cannot be read (not Debian?)".into()),
    };
    let want = mesa_version(&reference.version).unwrap_or("?");
    if !installed.starts_with(want) {
        return Some(format!("Mesa {installed} is installed, the reference frames were drawn by Mesa {want}"));
    }
    let width = if std::arch::is_x86_feature_detected!("avx512f") { "512 bits" } else { "256 bits" };
    if !reference.renderer.contains(width) {
        return Some(format!("llvmpipe here would use {width} vectors, the reference's is {:?}", reference.renderer));
    }
    None
}

/// The pixels of a PNG file (8-bit RGB).
fn read_png(path: &Path) -> (Vec<u8>, u32, u32) {
    use mujoco_rs::renderer::png;
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.color_type, info.bit_depth), (png::ColorType::Rgb, png::BitDepth::Eight), "{}", path.display());
    buf.truncate(info.buffer_size());
    (buf, info.height, info.width)
}

/// The arms' start pose (joints) and the gripper value, both arms.
fn hold_action(gripper: f64) -> [f64; 14] {
    let arm = [0.0, -0.96, 1.16, 0.0, -0.3, 0.0];
    let mut a = [0.0; 14];
    a[..6].copy_from_slice(&arm);
    a[6] = gripper;
    a[7..13].copy_from_slice(&arm);
    a[13] = gripper;
    a
}

#[test]
fn the_as_shipped_renderer_draws_gym_alohas_pixels() {
    let poses: Poses = serde_json::from_str(&std::fs::read_to_string(fixtures().join("poses.json")).unwrap()).unwrap();
    let reference: Renderer =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("renderer.json")).unwrap()).unwrap();
    if let Some(why) = driver_difference(&reference) {
        eprintln!("skipped: the GL driver differs from the reference frames' ({why}); pixels are not compared");
        return;
    }
    assert!(!poses.frames.is_empty());
    for frame in &poses.frames {
        let task = match frame.task.as_str() {
            "transfer" => Task::TransferCube,
            "insertion" => Task::Insertion,
            other => panic!("unknown task {other}"),
        };
        let config = EnvConfig { render: RenderSettings::as_shipped(480, 640), ..EnvConfig::default() };
        let mut env = AlohaEnv::new(task, config).unwrap();
        env.reset_with_objects(&frame.objects).unwrap();
        for _ in 0..frame.steps {
            env.step(&hold_action(frame.gripper)).unwrap();
        }
        let ours = env.render_top().unwrap().to_vec();
        let (theirs, height, width) = read_png(&fixtures().join(format!("{}.png", frame.name)));
        assert_eq!((height, width), (480, 640), "{}", frame.name);
        let differing = ours.iter().zip(&theirs).filter(|(a, b)| a != b).count();
        let worst = ours.iter().zip(&theirs).map(|(a, b)| a.abs_diff(*b)).max().unwrap_or(0);
        assert!(
            ours == theirs,
            "{}: {differing} of {} bytes differ from gym-aloha's frame (largest difference {worst})",
            frame.name,
            theirs.len()
        );
        // The comparison has teeth: without shadows and MSAA the frame differs.
        let plain = EnvConfig { render: RenderSettings::plain(480, 640), ..EnvConfig::default() };
        let mut env = AlohaEnv::new(task, plain).unwrap();
        env.reset_with_objects(&frame.objects).unwrap();
        for _ in 0..frame.steps {
            env.step(&hold_action(frame.gripper)).unwrap();
        }
        assert_ne!(env.render_top().unwrap(), &theirs[..], "{}: the plain renderer matched too", frame.name);
    }
    eprintln!("{} frames equal gym-aloha's byte for byte ({})", poses.frames.len(), reference.renderer);
}
