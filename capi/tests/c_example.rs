//! `examples/c/fountain.c`, compiled with the system's C compiler and linked against the static
//! library, prints the same particle count and position checksum as the same run through the
//! Rust API, and resumes bit for bit from a snapshot. Needs `cargo build --release -p
//! slod-capi` first (CI does it) and `cc`.

use slod::prelude::*;
use slod::scene::file::{Described, SceneFile};
use std::path::Path;
use std::process::Command;

const STEPS: usize = 300;

fn fnv1a(xyz: &[[f32; 3]]) -> u64 {
    let mut h = 0xcbf29ce484222325u64;
    for b in xyz.iter().flatten().flat_map(|x| x.to_le_bytes()) {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

#[test]
fn the_c_example_matches_the_rust_run() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let scene_file = root.join("examples/scenes/fountain.toml");
    // The Rust run.
    let Described::Field(scene) = SceneFile::read(&scene_file).unwrap().scene else {
        panic!("the fountain is a field scene");
    };
    let mut sim = SlodSim::new(&scene).unwrap();
    for _ in 0..STEPS {
        sim.step(1.0 / 60.0).unwrap();
    }
    let mut xyz = Vec::new();
    sim.positions_interleaved(&mut xyz);
    let expected = format!(
        "particles={} checksum={:016x} resumed=bitwise",
        sim.particles(),
        fnv1a(&xyz)
    );
    // The C run.
    // The workspace's target folder, or CARGO_TARGET_DIR's where the build put it there.
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or(root.join("target"), Into::into);
    let lib = target.join("release/libslod_c.a");
    assert!(
        lib.exists(),
        "{} is missing: run `cargo build --release -p slod-capi` first",
        lib.display()
    );
    let dir = std::env::temp_dir().join(format!("slod-c-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let exe = dir.join("fountain");
    let cc = Command::new(std::env::var("CC").unwrap_or("cc".into()))
        .args(["-O2", "-Wall", "-Werror", "-I"])
        .arg(root.join("include"))
        .arg(root.join("examples/c/fountain.c"))
        .arg(&lib)
        .args(["-lpthread", "-ldl", "-lm", "-o"])
        .arg(&exe)
        .output()
        .expect("a C compiler (cc)");
    assert!(
        cc.status.success(),
        "cc: {}",
        String::from_utf8_lossy(&cc.stderr)
    );
    let run = Command::new(&exe)
        .arg(&scene_file)
        .arg(STEPS.to_string())
        .current_dir(&dir)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(out.trim(), expected);
    std::fs::remove_dir_all(&dir).ok();
}
