//! `slod compare` on tiny scenes: the report has the documented schema and the pictures are
//! real PNG files (structure only; no timing is checked).

use std::path::{Path, PathBuf};
use std::process::Command;

fn run_compare(args: &[&str], dir: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_slod"))
        .arg("compare")
        .args(args)
        .arg("--out")
        .arg(dir)
        .output()
        .expect("the slod program runs");
    assert!(
        out.status.success(),
        "slod compare failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs `slod run <args> --json FILE`; returns its standard output and the frames it wrote.
fn run_json(args: &[&str], name: &str) -> (String, Vec<serde_json::Value>) {
    let path = temp(name);
    let out = Command::new(env!("CARGO_BIN_EXE_slod"))
        .arg("run")
        .args(args)
        .arg("--json")
        .arg(&path)
        .output()
        .expect("the slod program runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).expect("JSON parses");
    let _ = std::fs::remove_file(&path);
    let frames = v.as_array().expect("an array of frames").clone();
    (String::from_utf8_lossy(&out.stdout).into_owned(), frames)
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("slod-compare-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

const ROW_FIELDS: [&str; 24] = [
    "method",
    "max_cluster",
    "theta",
    "mean_cluster_size",
    "step_ms_mean",
    "step_ms_median",
    "step_ms_p95",
    "step_ms_p99",
    "step_ms_min",
    "step_ms_max",
    "frame_ms_mean",
    "frame_ms_median",
    "frame_ms_p95",
    "frame_ms_p99",
    "frame_ms_max",
    "speedup",
    "speedup_median",
    "extract_ms_mean",
    "extract_ms_median",
    "speedup_with_extraction",
    "position_error",
    "density_error",
    "energy_drift",
    "paper_speedup",
];

fn check_report(dir: &Path, scene: &str, methods: &[&str]) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json")).expect("report.json written");
    let v: serde_json::Value = serde_json::from_str(&text).expect("report.json parses");
    assert_eq!(v["scene"], scene);
    assert!(v["particles"].as_u64().unwrap() > 0);
    assert!(v["reference"].is_string());
    let rows = v["rows"].as_array().expect("rows is an array");
    for r in rows {
        for f in ROW_FIELDS {
            assert!(r.get(f).is_some(), "row lacks {f}: {r}");
        }
        let num = |f: &str| r[f].as_f64().unwrap_or_else(|| panic!("{f} in {r}"));
        assert!(num("step_ms_median") >= 0.0);
        // The order of the statistics (no timing is checked).
        assert!(num("step_ms_min") <= num("step_ms_median"));
        assert!(num("step_ms_median") <= num("step_ms_p95"));
        assert!(num("step_ms_p95") <= num("step_ms_p99"));
        assert!(num("step_ms_p99") <= num("step_ms_max"));
        assert!(
            num("step_ms_min") <= num("step_ms_mean") && num("step_ms_mean") <= num("step_ms_max")
        );
        assert!(num("frame_ms_median") <= num("frame_ms_p95"));
        assert!(num("frame_ms_p95") <= num("frame_ms_p99"));
        assert!(num("frame_ms_p99") <= num("frame_ms_max"));
        let frame = num("step_ms_mean") + num("extract_ms_mean");
        assert!((num("frame_ms_mean") - frame).abs() <= 1e-9 * frame.max(1.0));
        assert!(num("frame_ms_max") >= num("step_ms_max"));
        assert!(num("speedup") > 0.0);
        assert!(num("speedup_median") > 0.0);
        let m = r["method"].as_str().unwrap();
        assert!(
            [
                "no-slod",
                "slod",
                "slod-auto",
                "slod-governed",
                "slod-view",
                "barnes-hut",
                "direct",
                "subsample"
            ]
            .contains(&m),
            "{m}"
        );
        if m == "slod" || m == "slod-auto" || m == "subsample" {
            assert!(r["max_cluster"].as_u64().is_some());
        }
    }
    for m in methods {
        assert!(rows.iter().any(|r| r["method"] == *m), "no {m} row");
    }
    let csv = std::fs::read_to_string(dir.join("report.csv")).expect("report.csv written");
    assert_eq!(csv.lines().count(), rows.len() + 1);
    for png_name in [
        "speedup.png",
        "pareto.png",
        "frame_time.png",
        "snapshots.png",
    ] {
        check_png(&dir.join(png_name));
    }
    v
}

/// The file is a PNG of more than 100×100 pixels with some dark ones.
fn check_png(path: &Path) {
    let png_name = path.display();
    {
        let file = std::fs::File::open(path).expect("picture written");
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .expect("a PNG header");
        let (w, h) = reader.info().size();
        assert!(w > 100 && h > 100, "{png_name} is {w}x{h}");
        let mut buf = vec![0; reader.output_buffer_size().expect("a size")];
        reader.next_frame(&mut buf).expect("the image decodes");
        assert!(buf.iter().any(|&b| b < 128), "{png_name} is blank");
    }
}

#[test]
fn compare_fountain_writes_the_report_schema_and_pictures() {
    let dir = temp("fountain");
    run_compare(&["fountain", "--seconds", "0.3", "--sizes", "8,16"], &dir);
    let v = check_report(
        &dir,
        "fountain",
        &["no-slod", "slod", "slod-auto", "subsample"],
    );
    let rows = v["rows"].as_array().unwrap();
    // no-slod, SLOD at 2 sizes under each motion model, `auto` at the largest size under each,
    // subsampling at 2 sizes.
    assert_eq!(rows.len(), 9);
    let auto: Vec<(&str, u64)> = rows
        .iter()
        .filter(|r| r["method"] == "slod-auto")
        .map(|r| {
            (
                r["model"].as_str().unwrap(),
                r["max_cluster"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(auto, [("rigid", 16), ("linear", 16)]);
    let models: Vec<&str> = rows
        .iter()
        .filter(|r| r["method"] == "slod")
        .map(|r| r["model"].as_str().expect("every SLOD row names its model"))
        .collect();
    assert_eq!(models, ["rigid", "rigid", "linear", "linear"]);
    // Speed-ups against the no-SLOD row: of means, of medians.
    let reference = &rows[0];
    for r in rows {
        let ratio = |f: &str| reference[f].as_f64().unwrap() / r[f].as_f64().unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b;
        assert!(
            close(r["speedup"].as_f64().unwrap(), ratio("step_ms_mean")),
            "{r}"
        );
        assert!(close(
            r["speedup_median"].as_f64().unwrap(),
            ratio("step_ms_median")
        ));
        assert!(close(
            r["speedup_with_extraction"].as_f64().unwrap(),
            ratio("frame_ms_mean")
        ));
    }
    // Per-item costs on every row of a field scene: particles are born, stepped and extracted
    // in 0.3 s (they live 4 s, so deaths may be none: null); clusters relocate only under
    // SLOD. No colliders: no penetrations.
    for r in rows {
        for f in [
            "ns_per_birth",
            "ns_per_cluster_step",
            "extract_ns_per_particle",
        ] {
            assert!(r[f].as_f64().is_some_and(|x| x > 0.0), "{f} in {r}");
        }
        assert!(
            r["ns_per_death"].is_null() || r["ns_per_death"].as_f64() > Some(0.0),
            "{r}"
        );
        let slod = r["method"] == "slod" || r["method"] == "slod-auto";
        assert_eq!(r["ns_per_relocation"].is_number(), slod, "{r}");
        assert!(r["penetrations"].is_null(), "{r}");
    }
    let csv = std::fs::read_to_string(dir.join("report.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    for f in [
        "step_ms_mean",
        "step_ms_p99",
        "frame_ms_p95",
        "speedup_median",
        "ns_per_death",
        "penetrations",
    ] {
        assert!(header.contains(&f), "report.csv lacks {f}");
    }
    assert!(csv.lines().all(|l| l.split(',').count() == header.len()));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn compare_cones_counts_penetrations_on_every_row() {
    let dir = temp("cones");
    run_compare(&["cones", "--seconds", "0.5", "--sizes", "8"], &dir);
    let v = check_report(
        &dir,
        "cones",
        &["no-slod", "slod", "slod-auto", "subsample"],
    );
    for r in v["rows"].as_array().unwrap() {
        // The most particles inside a collider in any frame; none may be (the proptest of
        // tests/colliders.rs holds the engine to it).
        assert_eq!(r["penetrations"].as_u64(), Some(0), "{r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn compare_fountain_with_a_budget_adds_governed_rows_and_fig_8() {
    let dir = temp("fountain-governed");
    run_compare(
        &[
            "fountain",
            "--seconds",
            "1.5",
            "--sizes",
            "8",
            "--budget-ms",
            "0.01",
        ],
        &dir,
    );
    let v = check_report(&dir, "fountain", &["no-slod", "slod", "slod-governed"]);
    let governed: Vec<&serde_json::Value> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["method"] == "slod-governed")
        .collect();
    // Each motion model under each policy.
    let names: Vec<(String, String)> = governed
        .iter()
        .map(|r| (r["model"].to_string(), r["governor"].to_string()))
        .collect();
    assert_eq!(names.len(), 4, "{names:?}");
    for r in &governed {
        assert_eq!(r["budget_ms"].as_f64(), Some(0.01));
        let w = r["within_budget"].as_f64().expect("a fraction");
        assert!((0.0..=1.0).contains(&w), "{w}");
    }
    let series = v["governed"]
        .as_array()
        .expect("the governed runs over time");
    assert_eq!(series.len(), 4);
    for s in series {
        let n = s["time"].as_array().unwrap().len();
        assert_eq!(n, 90);
        assert_eq!(s["max_cluster"].as_array().unwrap().len(), n);
    }
    check_png(&dir.join("governor.png"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn compare_plummer_writes_the_report_schema_and_pictures() {
    let dir = temp("plummer");
    run_compare(
        &[
            "plummer",
            "--stars",
            "300",
            "--seconds",
            "1",
            "--sizes",
            "8",
            "--camera",
            "fly-in",
        ],
        &dir,
    );
    let v = check_report(
        &dir,
        "plummer",
        &["direct", "barnes-hut", "slod", "subsample", "slod-view"],
    );
    for r in v["rows"].as_array().unwrap() {
        assert!(r["density_error_in_view"].as_f64().is_some(), "{r}");
        assert!(r["popping_px"].as_f64().is_some_and(|p| p >= 0.0), "{r}");
    }
    let rows = v["rows"].as_array().unwrap();
    let models: Vec<&str> = rows
        .iter()
        .filter(|r| r["method"] == "slod" || r["method"] == "slod-view")
        .map(|r| r["model"].as_str().expect("every SLOD row names its model"))
        .collect();
    assert_eq!(models, ["rigid", "linear", "rigid", "linear"]);
    // One time unit: one sample of energy and Lagrangian radii for every run.
    let evolution = v["evolution"]
        .as_array()
        .expect("N-body reports carry evolution");
    assert_eq!(evolution.len(), rows.len());
    for e in evolution {
        assert_eq!(e["time"].as_array().unwrap().len(), 1, "{e}");
        let radii = e["lagrangian_radii"][0].as_array().unwrap();
        let r: Vec<f64> = radii.iter().map(|x| x.as_f64().unwrap()).collect();
        assert!(r[0] > 0.0 && r[0] < r[1] && r[1] < r[2], "{e}");
    }
    for f in [
        "energy_drift",
        "momentum_drift",
        "lagrangian_error",
        "force_error_rms",
        "density_error",
    ] {
        assert!(
            rows.iter()
                .all(|r| r[f].as_f64().is_some_and(f64::is_finite)),
            "an N-body row lacks a number for {f}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn run_plummer_json_has_the_per_frame_fields() {
    let (stdout, frames) = run_json(
        &["plummer", "--stars", "300", "--seconds", "0.005"],
        "run.json",
    );
    assert_eq!(frames.len(), 5);
    for f in &frames {
        for k in [
            "time",
            "bodies",
            "clusters",
            "interactions",
            "step_ms",
            "build_ms",
            "force_ms",
            "integrate_ms",
            "relocate_ms",
        ] {
            assert!(f[k].is_number(), "{k} missing in {f}");
        }
        assert!(f.get("energy_drift").is_some());
    }
    // Computed at the last frame, null before (energy every time unit by default).
    assert!(frames[0]["energy_drift"].is_null());
    assert!(frames[4]["energy_drift"]
        .as_f64()
        .is_some_and(f64::is_finite));
    assert!(
        stdout.contains("all 5 steps, step ms: mean ") && stdout.contains(", p99 "),
        "{stdout}"
    );
}

#[test]
fn run_fountain_json_has_the_cost_accounting_fields() {
    for model in ["rigid", "linear"] {
        let (stdout, frames) = run_json(
            &["fountain", "--seconds", "1", "--model", model],
            &format!("fountain-{model}.json"),
        );
        assert!(stdout.contains("median of the last"), "{stdout}");
        // The summary says which figure is which, for the step and the step plus extraction;
        // the steady-state medians stay the last line (scripts read it).
        assert!(
            stdout.contains("step ms: mean ") && stdout.contains("step + extraction ms: mean "),
            "{stdout}"
        );
        for what in ["median ", "p95 ", "p99 ", "max "] {
            assert!(stdout.contains(what), "{what} in {stdout}");
        }
        // (Without --json, that is; with it, "wrote the frames to ..." follows.)
        let last = stdout.lines().rfind(|l| !l.starts_with("wrote "));
        assert!(last.unwrap().starts_with("median of the last"), "{stdout}");
        assert_eq!(frames.len(), 60);
        for f in &frames {
            for k in [
                "births",
                "deaths",
                "relocations",
                "particles",
                "clusters",
                "step_ms",
            ] {
                assert!(f[k].is_number(), "{k} missing in {f}");
            }
            // Per-item costs are numbers where their count is not zero, null where it is.
            for (ns, count) in [
                ("ns_per_birth", "births"),
                ("ns_per_death", "deaths"),
                ("ns_per_relocation", "relocations"),
                ("ns_per_cluster", "clusters"),
            ] {
                let zero = f[count].as_u64() == Some(0);
                assert_eq!(f[ns].is_null(), zero, "{ns} against {count} in {f}");
            }
        }
        // The first stream emits from the first step on; by 1 s, particles have been born
        // every step and clusters relocate.
        assert!(frames.iter().all(|f| f["births"].as_u64() > Some(0)));
        assert!(frames.iter().any(|f| f["relocations"].as_u64() > Some(0)));
    }
}

#[test]
fn run_fountain_with_a_budget_records_the_governor_every_frame() {
    for governor in ["model", "paper"] {
        let (stdout, frames) = run_json(
            &[
                "fountain",
                "--seconds",
                "2",
                "--budget-ms",
                "0.0001",
                "--governor",
                governor,
            ],
            &format!("fountain-governed-{governor}.json"),
        );
        assert!(stdout.contains("governor: budget 0.000 ms"), "{stdout}");
        for f in &frames {
            assert_eq!(f["budget_ms"].as_f64(), Some(0.0001), "{f}");
            assert!(f["frame_ms"].as_f64().is_some_and(|t| t >= 0.0));
            let rois = f["roi_max_cluster"].as_array().expect("every ROI's size");
            assert_eq!(rois.last(), Some(&f["max_cluster"]));
        }
        // A budget no machine meets (0.1 µs): the background's size only grows.
        let k: Vec<u64> = frames
            .iter()
            .map(|f| f["max_cluster"].as_u64().unwrap())
            .collect();
        assert!(k.windows(2).all(|w| w[1] >= w[0]), "{governor}: {k:?}");
        assert!(k.last() > k.first(), "{governor}: {k:?}");
    }
    // Without a governor the fields are null; with --no-slod a budget is an error.
    let (_, frames) = run_json(
        &["fountain", "--seconds", "0.1"],
        "fountain-ungoverned.json",
    );
    assert!(frames
        .iter()
        .all(|f| f["budget_ms"].is_null() && f["max_cluster"].is_null()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_slod"))
        .args(["run", "fountain", "--no-slod", "--budget-ms", "5"])
        .output()
        .unwrap();
    assert!(!out.status.success());
}

#[test]
fn compare_fountain_with_a_camera_adds_view_rows_and_measures_every_row_in_view() {
    let dir = temp("fountain-camera");
    run_compare(
        &[
            "fountain",
            "--seconds",
            "1",
            "--sizes",
            "8",
            "--camera",
            "orbit",
        ],
        &dir,
    );
    let v = check_report(
        &dir,
        "fountain",
        &["no-slod", "slod", "slod-view", "subsample"],
    );
    let rows = v["rows"].as_array().unwrap();
    let views: Vec<&str> = rows
        .iter()
        .filter(|r| r["method"] == "slod-view")
        .map(|r| r["model"].as_str().unwrap())
        .collect();
    assert_eq!(views, ["rigid", "linear"]);
    for r in rows {
        let e = r["density_error_in_view"]
            .as_f64()
            .expect("every row in view");
        assert!((0.0..=2.0).contains(&e), "{r}");
        assert!(r["popping_px"].as_f64().is_some_and(|p| p >= 0.0), "{r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn positions_out_writes_the_live_particles_by_id_the_same_on_every_run() {
    let run = |args: &[&str], name: &str| {
        let path = temp(name);
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_slod"))
            .arg("run")
            .args(args)
            .arg("--positions-out")
            .arg(&path)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let bytes = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        bytes
    };
    for (args, n) in [
        (&["fountain", "--seconds", "1"][..], None),
        (
            &["plummer", "--stars", "200", "--seconds", "0.01"][..],
            Some(200),
        ),
    ] {
        let a = run(args, "positions-a");
        let b = run(args, "positions-b");
        assert!(
            !a.is_empty() && a.len() % 12 == 0,
            "{args:?}: {} bytes",
            a.len()
        );
        if let Some(n) = n {
            assert_eq!(a.len(), 12 * n);
        }
        assert!(a == b, "{args:?}: two runs differ");
        let x = f32::from_le_bytes(a[0..4].try_into().unwrap());
        assert!(x.is_finite());
    }
}

#[test]
fn save_and_load_through_the_program_resume_bit_for_bit() {
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_slod"))
            .arg("run")
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let (a, b, s) = (
        temp("straight.bin"),
        temp("resumed.bin"),
        temp("saved.slod"),
    );
    let p = |x: &PathBuf| x.to_str().unwrap().to_string();
    run(&["fountain", "--seconds", "2", "--positions-out", &p(&a)]);
    run(&["fountain", "--seconds", "1", "--save", &p(&s)]);
    run(&[
        "fountain",
        "--load",
        &p(&s),
        "--seconds",
        "1",
        "--positions-out",
        &p(&b),
    ]);
    let (x, y) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(!x.is_empty());
    assert!(x == y, "2 s straight and 1 s + save + load + 1 s differ");
    // The N-body program too.
    let nb = ["plummer", "--stars", "300"];
    run(&[&nb[..], &["--seconds", "0.02", "--positions-out", &p(&a)]].concat());
    run(&[&nb[..], &["--seconds", "0.01", "--save", &p(&s)]].concat());
    run(&[
        &nb[..],
        &[
            "--load",
            &p(&s),
            "--seconds",
            "0.01",
            "--positions-out",
            &p(&b),
        ],
    ]
    .concat());
    let (x, y) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(x.len(), 300 * 12);
    assert!(x == y, "plummer: straight and saved + loaded differ");
    for f in [a, b, s] {
        let _ = std::fs::remove_file(f);
    }
}
