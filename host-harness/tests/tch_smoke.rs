//! libtorch works from Rust: a small MLP learns `y = sin(x)` with Adam, and its
//! weights survive a safetensors save and load bit for bit.

use host_harness::torch_check::{self, sine_batch, sine_mlp};
use tch::nn::{self, Module};
use tch::Device;

/// A fresh, unique folder under the system temp dir.
fn temp_dir(tag: &str) -> std::path::PathBuf {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    let dir = std::env::temp_dir().join(format!("host-harness-{tag}-{}-{nanos}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn mlp_loss_falls_with_adam() {
    tch::manual_seed(7);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = sine_mlp(&vs.root());
    let (x, y) = sine_batch(256);
    let report = torch_check::fit(&vs, &net, &x, &y, 100, 1e-2).unwrap();
    assert!(
        report.final_loss < 0.5 * report.initial_loss,
        "loss {} -> {}: did not halve",
        report.initial_loss,
        report.final_loss
    );
}

#[test]
fn safetensors_roundtrip_is_bitwise_exact() {
    tch::manual_seed(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = sine_mlp(&vs.root());
    let (x, y) = sine_batch(64);
    torch_check::fit(&vs, &net, &x, &y, 5, 1e-2).unwrap();

    let dir = temp_dir("tch");
    let file = dir.join("mlp.safetensors");
    vs.save(&file).unwrap();
    assert!(file.metadata().unwrap().len() > 0, "empty safetensors file");

    let mut fresh = nn::VarStore::new(Device::Cpu);
    let fresh_net = sine_mlp(&fresh.root());
    let before = tch::no_grad(|| fresh_net.forward(&x));
    let trained = tch::no_grad(|| net.forward(&x));
    assert!(!before.equal(&trained), "a freshly initialised MLP should differ from the trained one");

    fresh.load(&file).unwrap();
    let after = tch::no_grad(|| fresh_net.forward(&x));
    assert!(after.equal(&trained), "outputs differ after the safetensors round trip");
    for (name, saved) in vs.variables() {
        let loaded = &fresh.variables()[&name];
        assert!(saved.equal(loaded), "variable {name} differs after loading");
    }
    // The library helper agrees.
    assert!(torch_check::safetensors_roundtrip(&vs, &net, &dir.join("again.safetensors"), &x).unwrap());
    std::fs::remove_dir_all(&dir).unwrap();
}
