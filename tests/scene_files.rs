//! Scene files: the example files describe the built-in scenes exactly, and every kind of bad
//! file gets a one-line error naming the line, the key and the reason, from the library and
//! from the program (which exits non-zero).

use slod::compare::scenes::{dump, field_scene, FieldArgs, FieldKind};
use slod::scene::file::{Described, SceneFile};
use std::process::Command;

fn example(name: &str) -> String {
    std::fs::read_to_string(format!(
        "{}/examples/scenes/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

#[test]
fn the_example_files_are_the_built_in_scenes() {
    for (name, kind) in [
        ("fountain", FieldKind::Fountain),
        ("cones", FieldKind::Cones),
        ("storm", FieldKind::Storm),
    ] {
        assert_eq!(example(name), dump(name).unwrap(), "{name}.toml is stale");
        let loaded = SceneFile::parse(&example(name), name).unwrap();
        let Described::Field(scene) = loaded.scene else {
            panic!("{name} is a field scene");
        };
        let built_in = field_scene(&FieldArgs::new(kind)).unwrap();
        // Every field, emitter streams and ROI parameters included.
        assert_eq!(format!("{scene:?}"), format!("{built_in:?}"), "{name}");
    }
    for name in ["galaxy", "plummer"] {
        assert_eq!(example(name), dump(name).unwrap(), "{name}.toml is stale");
        assert!(matches!(
            SceneFile::parse(&example(name), name).unwrap().scene,
            Described::Nbody(_)
        ));
    }
}

/// The fountain's file with `from` replaced by `to` (the first time it occurs).
fn edited(from: &str, to: &str) -> String {
    let text = example("fountain");
    assert!(text.contains(from), "{from:?} is in the file");
    text.replacen(from, to, 1)
}

fn line_of(text: &str, needle: &str) -> usize {
    text[..text.find(needle).unwrap()].matches('\n').count() + 1
}

/// The error for `text`: one line, naming `key`, line `line` and holding `reason`.
#[track_caller]
fn bad(text: &str, key: &str, line: usize, reason: &str) {
    let e = SceneFile::parse(text, "bad.toml").unwrap_err().to_string();
    assert!(!e.contains('\n'), "one line: {e:?}");
    let head = format!("bad.toml:{line}: {key}: ");
    assert!(e.starts_with(&head), "{e:?} should start with {head:?}");
    assert!(e.contains(reason), "{e:?} should say {reason:?}");
}

#[test]
fn an_unknown_key_is_named_with_its_line() {
    let text = edited("topdown_every = 10", "topdown_every = 10\ncolour = \"red\"");
    bad(
        &text,
        "colour",
        line_of(&text, "colour"),
        "unknown field `colour`",
    );
}

#[test]
fn a_wrong_type_is_named_with_its_line() {
    let text = edited("dt = 0.016666668", "dt = \"fast\"");
    bad(&text, "dt", line_of(&text, "dt = \"fast\""), "invalid type");
}

#[test]
fn an_out_of_range_value_is_named_with_its_line() {
    let text = edited("max_cluster = 16", "max_cluster = 0");
    bad(
        &text,
        "max_cluster",
        line_of(&text, "max_cluster = 0"),
        "at least 1",
    );
    let text = edited("rate = 1000.0", "rate = -5.0");
    bad(&text, "rate", line_of(&text, "rate = -5.0"), "-5");
    let text = edited("dt = 0.016666668", "dt = -0.01");
    bad(&text, "dt", line_of(&text, "dt = -0.01"), "finite and > 0");
}

#[test]
fn a_bad_turbulent_wind_or_emission_volume_is_named_with_its_line() {
    let storm = example("storm");
    let edit = |from: &str, to: &str| {
        assert!(storm.contains(from), "{from:?} is in the storm's file");
        storm.replacen(from, to, 1)
    };
    let text = edit("length_scale = 128.0", "length_scale = -1.0");
    bad(
        &text,
        "length_scale",
        line_of(&text, "length_scale = -1.0"),
        "length scale must be > 0",
    );
    let text = edit("amplitude = 1.5", "amplitude = -2.0");
    bad(
        &text,
        "amplitude",
        line_of(&text, "amplitude = -2.0"),
        ">= 0",
    );
    let text = edit("sweep = 30", "sweep = 0");
    bad(
        &text,
        "sweep",
        line_of(&text, "sweep = 0"),
        "at least 1 step",
    );
    let text = edit("amplitude = 1.5", "amplitude = 1.5\ngustiness = 3.0");
    bad(
        &text,
        "gustiness",
        line_of(&text, "gustiness"),
        "unknown field `gustiness`",
    );
    // Turbulence without drag: the air cannot move anything.
    let text = edit("drag = 4.0\n", "");
    let e = SceneFile::parse(&text, "bad.toml").unwrap_err().to_string();
    assert!(e.contains("turbulence") && e.contains("needs drag"), "{e}");
}

#[test]
fn a_missing_background_roi_is_named() {
    // The background is the last ROI: make it a box.
    let text = edited(
        "[field.rois.region.everywhere.grid]",
        "[field.rois.region.box]",
    );
    let e = SceneFile::parse(&text, "bad.toml").unwrap_err().to_string();
    assert!(!e.contains('\n'), "{e:?}");
    assert!(e.contains("rois") && e.contains("background"), "{e:?}");
}

#[test]
fn a_file_that_is_not_toml_is_named_with_its_line() {
    let text = "name = \"x\"\nthis is [not toml\n";
    let e = SceneFile::parse(text, "bad.toml").unwrap_err().to_string();
    assert!(!e.contains('\n'), "{e:?}");
    assert!(e.starts_with("bad.toml:2: "), "{e:?}");
}

#[test]
fn the_program_prints_one_line_and_exits_non_zero_on_a_bad_file() {
    let dir = std::env::temp_dir().join(format!("slod-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        (
            "unknown",
            edited("topdown_every = 10", "topdown_every = 10\ncolour = 1"),
        ),
        ("type", edited("dt = 0.016666668", "dt = \"fast\"")),
        ("range", edited("max_cluster = 16", "max_cluster = 0")),
        ("not-toml", "[[[".to_string()),
    ];
    for (name, text) in cases {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_slod"))
            .args(["run", "--seconds", "0.1", "--scene"])
            .arg(&path)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{name}: exits non-zero");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{name}: one line: {err:?}"
        );
        assert!(
            err.contains(&format!("{}:", path.display())),
            "{name}: {err:?}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn compare_on_a_scene_file_gives_the_built_in_comparison() {
    let dir = std::env::temp_dir().join(format!("slod-scene-compare-{}", std::process::id()));
    let report = |args: &[&str], out: &str| -> serde_json::Value {
        let out = dir.join(out);
        let status = Command::new(env!("CARGO_BIN_EXE_slod"))
            .arg("compare")
            .args(args)
            .args(["--seconds", "0.5", "--sizes", "8", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            status.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&status.stderr)
        );
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
    };
    let file = format!(
        "{}/examples/scenes/fountain.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let (a, b) = (report(&["fountain"], "a"), report(&["--scene", &file], "b"));
    let rows = |r: &serde_json::Value| r["rows"].as_array().unwrap().clone();
    assert_eq!(rows(&a).len(), rows(&b).len());
    for (x, y) in rows(&a).iter().zip(&rows(&b)) {
        for k in [
            "method",
            "model",
            "max_cluster",
            "position_error",
            "density_error",
        ] {
            assert_eq!(x[k], y[k], "{k}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
