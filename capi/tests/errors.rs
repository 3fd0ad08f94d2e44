//! The C ABI's errors: null pointers, bad scene text, bad steps and calls an engine lacks come
//! back as status codes with a message, never as a crash or an unwind.

use slod_c::*;
use std::ffi::{CStr, CString};
use std::ptr;

fn last_error() -> String {
    // SAFETY: the library returns a NUL-terminated string valid until the next call.
    unsafe { CStr::from_ptr(slod_last_error()) }
        .to_string_lossy()
        .into_owned()
}

fn scene(name: &str) -> CString {
    let path = format!(
        "{}/../examples/scenes/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    CString::new(std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn bad_input_is_a_status_with_a_message() {
    let mut sim = ptr::null_mut();
    // SAFETY: every pointer passed is valid or deliberately null.
    unsafe {
        assert_eq!(
            slod_sim_from_toml(ptr::null(), &mut sim),
            SlodStatus::NullArgument
        );
        assert!(last_error().contains("null"), "{}", last_error());
        let bad = CString::new("name = \"x\"\n[field]\ndt = \"fast\"\n").unwrap();
        assert_eq!(
            slod_sim_from_toml(bad.as_ptr(), &mut sim),
            SlodStatus::Invalid
        );
        assert!(
            last_error().starts_with("<string>:3: dt: "),
            "{}",
            last_error()
        );
        assert!(sim.is_null(), "nothing was made");
        assert_eq!(
            slod_sim_from_toml(scene("fountain").as_ptr(), ptr::null_mut()),
            SlodStatus::NullArgument
        );
        assert_eq!(
            slod_sim_step(ptr::null_mut(), 0.01),
            SlodStatus::NullArgument
        );
        assert_eq!(
            slod_sim_from_toml(scene("fountain").as_ptr(), &mut sim),
            SlodStatus::Ok
        );
        assert_eq!(slod_sim_step(sim, f64::NAN), SlodStatus::Invalid);
        assert!(last_error().contains("dt"), "{}", last_error());
        assert_eq!(slod_sim_step(sim, 1.0 / 60.0), SlodStatus::Ok);
        let mut need = 0usize;
        let mut two = [0f32; 2];
        assert_eq!(
            slod_sim_positions(sim, two.as_mut_ptr(), 2, &mut need),
            SlodStatus::BufferTooSmall
        );
        assert!(need > 2 && need.is_multiple_of(3));
        let (min, max) = ([1.0f32; 3], [0.0f32; 3]);
        assert_eq!(
            slod_sim_set_roi_box(sim, 0, min.as_ptr(), max.as_ptr()),
            SlodStatus::Invalid
        );
        assert_eq!(
            slod_sim_set_emitter_position(sim, 99, min.as_ptr(), -1),
            SlodStatus::Invalid
        );
        let missing = CString::new("/nonexistent/dir/x.snapshot").unwrap();
        assert_eq!(slod_sim_save(sim, missing.as_ptr()), SlodStatus::Io);
        assert_eq!(
            slod_sim_load(missing.as_ptr(), &mut ptr::null_mut()),
            SlodStatus::Io
        );
        // Snapshots (issue 20): the C ABI writes the library's own format, which the Rust
        // engine reads; a corrupted, truncated or foreign file is a BadSnapshot status whose
        // message names the mismatch, and never a crash.
        let dir = std::env::temp_dir().join(format!("slod-capi-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("f.snapshot");
        let cfile = CString::new(file.to_str().unwrap()).unwrap();
        assert_eq!(slod_sim_save(sim, cfile.as_ptr()), SlodStatus::Ok);
        let bytes = std::fs::read(&file).unwrap();
        let header = slod::snapshot::header(&bytes).unwrap();
        assert_eq!(header.kind, slod::snapshot::EngineKind::FieldSlod);
        assert!(slod::system::SlodSim::load(&bytes[..]).is_ok());
        let mut again = ptr::null_mut();
        assert_eq!(slod_sim_load(cfile.as_ptr(), &mut again), SlodStatus::Ok);
        slod_sim_free(again);
        let mut flipped = bytes.clone();
        let k = flipped.len() / 2;
        flipped[k] ^= 0x10;
        let mut cut = bytes.clone();
        cut.truncate(bytes.len() - 7);
        let mut baseline = Vec::new();
        let scene = slod::scene::fountain::fountain(&Default::default()).unwrap();
        let base = slod::system::BaselineSim::new(&scene).unwrap();
        slod::system::Simulation::save(&base, &mut baseline).unwrap();
        for (what, b, says) in [
            ("a flipped byte", flipped, "checksum"),
            ("a truncated file", cut, "truncated"),
            ("a baseline's snapshot", baseline, "engine"),
            (
                "not a snapshot",
                b"F not one".to_vec(),
                "not a slod snapshot",
            ),
        ] {
            std::fs::write(&file, &b).unwrap();
            let mut out = ptr::null_mut();
            assert_eq!(
                slod_sim_load(cfile.as_ptr(), &mut out),
                SlodStatus::BadSnapshot,
                "{what}"
            );
            assert!(out.is_null(), "{what}: nothing is handed out");
            let msg = last_error();
            assert!(msg.to_lowercase().contains(says), "{what}: {msg}");
        }
        std::fs::remove_dir_all(&dir).ok();
        slod_sim_free(sim);
        // An N-body simulation has no emitters and no composition data.
        let mut nb = ptr::null_mut();
        let small = CString::new("name = \"p\"\n[plummer]\nbodies = 200\n").unwrap();
        assert_eq!(slod_sim_from_toml(small.as_ptr(), &mut nb), SlodStatus::Ok);
        assert_eq!(slod_sim_advance(nb), SlodStatus::Ok);
        let p = [0f32; 3];
        assert_eq!(
            slod_sim_set_emitter_position(nb, 0, p.as_ptr(), -1),
            SlodStatus::Unsupported
        );
        let mut info = SlodStepInfo::default();
        assert_eq!(slod_sim_info(nb, &mut info), SlodStatus::Ok);
        assert_eq!(info.particles, 200);
        assert!(info.interactions > 0);
        slod_sim_free(nb);
        slod_sim_free(ptr::null_mut());
    }
}
