//! Loads both ALOHA joint-space task scenes, steps them and renders the `top`
//! camera offscreen (EGL; Mesa llvmpipe without a GPU). A blank, black or
//! red-free frame fails.

use host_harness::sim::{self, image, RenderOptions, Scene};

/// Image size of the check: 120 rows by 160 columns.
const HEIGHT: usize = 120;
const WIDTH: usize = 160;

/// Physics steps before the frame is rendered.
const STEPS: usize = 100;

/// Loads `file`, steps it, renders `top` and checks the frame; returns the
/// number of strongly red pixels.
fn render_and_check(file: &str, min_red: usize) -> usize {
    let mut scene = Scene::load(file).unwrap_or_else(|e| panic!("{e:#}"));
    let t0 = scene.time();
    scene.step(STEPS);
    let dt = scene.model().opt().timestep;
    assert!(
        (scene.time() - t0 - STEPS as f64 * dt).abs() < 1e-9,
        "{file}: {STEPS} steps should advance time by {STEPS} x {dt} s"
    );

    let rgb =
        scene.render_rgb(sim::TOP_CAMERA, HEIGHT, WIDTH, RenderOptions::default()).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(rgb.len(), HEIGHT * WIDTH * 3, "{file}: wrong frame size");
    assert!(!image::is_uniform(&rgb), "{file}: the frame is a single colour (blank render)");

    let red = image::count_strongly_red(&rgb);
    assert!(red >= min_red, "{file}: {red} strongly red pixels, expected at least {min_red}");
    // The red object is small: most of the frame must be table and arms.
    assert!(red < HEIGHT * WIDTH / 10, "{file}: {red} red pixels is too many for one small object");
    red
}

#[test]
fn transfer_cube_renders_red_cube() {
    // Measured: 16 strongly red pixels at 120x160 (the 4 cm cube from above;
    // 271 at 480x640). Half of that still proves the cube is drawn.
    render_and_check(sim::TRANSFER_CUBE_XML, 8);
}

#[test]
fn insertion_renders_red_peg() {
    // Measured: 24 strongly red pixels at 120x160 (the 12 cm x 2 cm peg; the
    // socket's red pin is hidden under the socket's top plate; 413 at 480x640).
    render_and_check(sim::INSERTION_XML, 12);
}

#[test]
fn shadows_and_msaa_change_the_frame() {
    let mut scene = Scene::load(sim::INSERTION_XML).unwrap_or_else(|e| panic!("{e:#}"));
    scene.step(STEPS);
    let mut render = |options| scene.render_rgb(sim::TOP_CAMERA, HEIGHT, WIDTH, options).unwrap();
    let plain = render(RenderOptions::default());
    assert_eq!(plain, render(RenderOptions::default()), "rendering the same state twice should match");
    let shadows = render(RenderOptions { shadows: true, msaa_samples: 0 });
    let msaa = render(RenderOptions { shadows: false, msaa_samples: 4 });
    assert_ne!(plain, shadows, "shadows on should darken part of the table");
    assert_ne!(plain, msaa, "MSAA should soften edges");
    // Shadows darken the frame overall.
    let brightness = |rgb: &[u8]| rgb.iter().map(|&v| u64::from(v)).sum::<u64>();
    assert!(
        brightness(&shadows) < brightness(&plain),
        "shadows on should darken the frame: {} vs {}",
        brightness(&shadows),
        brightness(&plain)
    );
}

#[test]
fn missing_scene_names_the_setup_command() {
    let err = Scene::load("no_such_scene.xml").unwrap_err();
    assert!(format!("{err:#}").contains("cargo xtask setup"), "unhelpful error: {err:#}");
}
