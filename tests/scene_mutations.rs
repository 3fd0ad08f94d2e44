//! Mutated scene files (issue 20): the example files with lines deleted or duplicated, values
//! swapped between lines, numbers made huge, tiny, zero, negative or non-finite, and values of
//! the wrong type. Each is always either an error naming the file and a line in it, or a
//! scene that passes validation, builds its engines and runs 10 steps to a finite state. A
//! panic, an error of another kind, a failed step or a NaN is a failure.
//!
//! The N-body examples' body counts are cut to a few hundred before mutating, so that a case
//! runs in milliseconds (a mutation can still make them anything).

use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;
use slod::dynamics::gravity::{BarnesHut, Gravity};
use slod::glam::Vec3;
use slod::prelude::*;
use slod::scene::file::{Described, SceneFile};
use slod::system::{NbodyBaseline, ParticleStates, SlodNbody};

const ORIGIN: &str = "mutated.toml";
const FILES: [&str; 5] = ["fountain", "cones", "storm", "galaxy", "plummer"];

fn example(name: &str) -> String {
    let text = std::fs::read_to_string(format!(
        "{}/examples/scenes/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    text.replace("stars = 100000", "stars = 600")
        .replace("bodies = 100000", "bodies = 300")
}

/// Numbers a number may become.
const NUMBERS: [&str; 16] = [
    "1e30",
    "-1e30",
    "3.0e38",
    "1e300",
    "1e-40",
    "4294967295",
    "9223372036854775807",
    "-9223372036854775808",
    "-1",
    "0",
    "0.0",
    "-0.0",
    "nan",
    "inf",
    "-inf",
    "1e9",
];

/// Values of another type a whole value may become.
const VALUES: [&str; 8] = [
    "\"text\"",
    "true",
    "[1, 2]",
    "[]",
    "{ a = 1 }",
    "1.5",
    "7",
    "[nan, inf, -inf]",
];

#[derive(Debug, Clone)]
enum Mutation {
    DeleteLine(usize),
    DuplicateLine(usize),
    /// The values of two `key = value` lines swapped.
    SwapValues(usize, usize),
    /// The `k`-th number in the file replaced.
    Number(usize, &'static str),
    /// The value of the `k`-th `key = value` line replaced.
    Value(usize, &'static str),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        1 => any::<usize>().prop_map(Mutation::DeleteLine),
        1 => any::<usize>().prop_map(Mutation::DuplicateLine),
        1 => (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::SwapValues(a, b)),
        3 => (any::<usize>(), prop::sample::select(&NUMBERS[..])).prop_map(|(k, n)| Mutation::Number(k, n)),
        1 => (any::<usize>(), prop::sample::select(&VALUES[..])).prop_map(|(k, v)| Mutation::Value(k, v)),
    ]
}

/// The byte ranges of the numbers in `text` outside strings.
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let (mut i, mut quoted) = (0, false);
    while i < b.len() {
        let c = b[i];
        if c == b'"' {
            quoted = !quoted;
        }
        let starts = !quoted
            && (c.is_ascii_digit() || (c == b'-' && b.get(i + 1).is_some_and(u8::is_ascii_digit)))
            && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'));
        if starts {
            let mut j = i + 1;
            while j < b.len()
                && (b[j].is_ascii_digit() || matches!(b[j], b'.' | b'e' | b'E' | b'-' | b'+'))
            {
                j += 1;
            }
            out.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// The lines that hold `key = value`, as (line index, byte offset of the value in the line).
fn assignments(lines: &[String]) -> Vec<(usize, usize)> {
    lines
        .iter()
        .enumerate()
        .filter(|(_, l)| !l.starts_with('['))
        .filter_map(|(i, l)| l.find(" = ").map(|at| (i, at + 3)))
        .collect()
}

fn apply(text: &str, m: &Mutation) -> String {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    match *m {
        Mutation::DeleteLine(k) => {
            lines.remove(k % lines.len());
        }
        Mutation::DuplicateLine(k) => {
            let k = k % lines.len();
            lines.insert(k, lines[k].clone());
        }
        Mutation::SwapValues(a, b) => {
            let asg = assignments(&lines);
            let ((la, va), (lb, vb)) = (asg[a % asg.len()], asg[b % asg.len()]);
            let (x, y) = (lines[la][va..].to_string(), lines[lb][vb..].to_string());
            lines[la].replace_range(va.., &y);
            lines[lb].replace_range(vb.., &x);
        }
        Mutation::Number(k, to) => {
            let nums = numbers(text);
            let (i, j) = nums[k % nums.len()];
            return format!("{}{to}{}", &text[..i], &text[j..]);
        }
        Mutation::Value(k, to) => {
            let asg = assignments(&lines);
            let (l, v) = asg[k % asg.len()];
            lines[l].replace_range(v.., to);
        }
    }
    lines.join("\n") + "\n"
}

fn finite(s: &ParticleStates) -> bool {
    s.pos.iter().chain(&s.vel).flatten().all(|x| x.is_finite())
}

/// Ten steps of `sim`: every one `Ok`, the state finite after each.
fn ten_steps<S: Simulation>(sim: &mut S, what: &str) -> std::result::Result<(), TestCaseError> {
    let mut st = ParticleStates::default();
    for step in 0..10 {
        if let Err(e) = sim.advance() {
            return Err(TestCaseError::fail(format!("{what}: step {step}: {e}")));
        }
        sim.states(&mut st);
        prop_assert!(finite(&st), "{what}: a non-finite state after step {step}");
    }
    Ok(())
}

/// The verdict on one mutated file: an error naming the file and a line of it, or engines
/// that run.
fn check(text: &str) -> std::result::Result<(), TestCaseError> {
    let lines = text.lines().count();
    let loaded = match SceneFile::parse(text, ORIGIN) {
        Err(SlodError::SceneFile {
            origin, line, key, ..
        }) => {
            prop_assert_eq!(&origin, ORIGIN);
            prop_assert!(
                (1..=lines.max(1)).contains(&line),
                "line {line} of {lines} (key {key:?})"
            );
            return Ok(());
        }
        Err(e) => return Err(TestCaseError::fail(format!("not a scene-file error: {e}"))),
        Ok(loaded) => loaded,
    };
    match loaded.scene {
        Described::Field(scene) => {
            let slod = SlodSim::new(&scene);
            prop_assert!(slod.is_ok(), "SlodSim::new: {:?}", slod.err());
            ten_steps(&mut slod.unwrap(), "SLOD")?;
            let base = BaselineSim::new(&scene);
            prop_assert!(base.is_ok(), "BaselineSim::new: {:?}", base.err());
            ten_steps(&mut base.unwrap(), "baseline")?;
        }
        Described::Nbody(scene) => {
            let g = || Gravity::BarnesHut(BarnesHut::new(0.5, scene.softening).unwrap());
            let slod = SlodNbody::new(&scene, g());
            prop_assert!(slod.is_ok(), "SlodNbody::new: {:?}", slod.err());
            ten_steps(&mut slod.unwrap(), "N-body SLOD")?;
            let base = NbodyBaseline::new(&scene, g());
            prop_assert!(base.is_ok(), "NbodyBaseline::new: {:?}", base.err());
            ten_steps(&mut base.unwrap(), "N-body baseline")?;
        }
    }
    Ok(())
}

/// `text` is refused at line `line` (1-based) naming `key`.
#[track_caller]
fn refused_at(text: &str, line: usize, key: &str) {
    let e = SceneFile::parse(text, ORIGIN)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    let head = format!("{ORIGIN}:{line}: {key}: ");
    assert!(e.starts_with(&head), "{e:?} should start with {head:?}");
}

fn line_of(text: &str, needle: &str) -> usize {
    text[..text.find(needle).expect(needle)]
        .matches('\n')
        .count()
        + 1
}

/// `example(name)` with `from` replaced by `to`, refused at `to`'s line naming `key`.
#[track_caller]
fn edit_refused(name: &str, from: &str, to: &str, key: &str) {
    let text = example(name);
    assert!(text.contains(from), "{from:?} in {name}");
    let text = text.replacen(from, to, 1);
    refused_at(&text, line_of(&text, to), key);
}

// The cases this test found (issue 20), each refused where the file says it now.

#[test]
fn a_step_that_would_give_billions_of_births_is_refused_before_allocating() {
    // dt = 1e9 asked the storm's emitter for a 28 GB batch, which aborted the process.
    edit_refused("storm", "dt = 0.016666668", "dt = 1e9", "dt");
    edit_refused("fountain", "rate = 1000.0", "rate = 1e30", "rate");
    // At the largest rate (10^7 a second) a step of 1/60 s is fine; steps past 1 s (10^7
    // births) are refused, and nothing changes.
    let text = example("fountain").replacen("rate = 1000.0", "rate = 10000000.0", 1);
    let Described::Field(scene) = SceneFile::parse(&text, ORIGIN).unwrap().scene else {
        panic!("a field scene");
    };
    let mut sim = SlodSim::new(&scene).unwrap();
    let mut base = BaselineSim::new(&scene).unwrap();
    for dt in [2.0, 1e9] {
        let e = sim.step(dt).unwrap_err().to_string();
        assert!(e.contains("dt = ") && e.contains("1 s"), "{e}");
        assert!(base.step(dt).is_err());
    }
    assert_eq!((sim.particles(), sim.time()), (0, 0.0));
    assert_eq!((base.particles(), base.time()), (0, 0.0));
    sim.advance().unwrap();
    assert!(sim.particles() > 100_000);
}

#[test]
fn huge_speeds_forces_and_lengths_are_refused_instead_of_stepping_to_nan() {
    edit_refused("fountain", "speed = 9.5", "speed = 1e30", "speed");
    edit_refused(
        "fountain",
        "gravity = [0.0, -9.81, 0.0]",
        "gravity = [0.0, -3e38, 0.0]",
        "gravity",
    );
    edit_refused(
        "fountain",
        "position = [0.0, 1.0, 0.0]",
        "position = [1e10, 1.0, 0.0]",
        "position",
    );
    edit_refused(
        "storm",
        "length_scale = 128.0",
        "length_scale = 1e-40",
        "length_scale",
    );
    edit_refused("storm", "amplitude = 1.5", "amplitude = 1e30", "amplitude");
    // A gradient of 10^9 1/s: the linear model's Φ overflowed within five steps.
    edit_refused("storm", "amplitude = 1.5", "amplitude = 1e9", "amplitude");
    edit_refused(
        "fountain",
        "shear = [0.12, 0.0, 0.0]",
        "shear = [1e9, 0.0, 0.0]",
        "shear",
    );
    edit_refused(
        "galaxy",
        "bulge_scale = 0.2",
        "bulge_scale = 1e30",
        "bulge_scale",
    );
    edit_refused(
        "galaxy",
        "heavy_mass_ratio = 100.0",
        "heavy_mass_ratio = 1e30",
        "heavy_mass_ratio",
    );
    edit_refused("galaxy", "dt = 0.01", "dt = 1e9", "dt");
    edit_refused(
        "plummer",
        "softening = 0.01",
        "softening = 3.0e38",
        "softening",
    );
}

#[test]
fn a_plummer_file_with_a_nan_softening_is_refused_at_its_line() {
    // It passed the file and only the engine's gravity refused it, with no line.
    edit_refused(
        "plummer",
        "softening = 0.01",
        "softening = nan",
        "softening",
    );
}

#[test]
fn a_grid_too_large_is_refused_by_the_file_not_by_the_engine() {
    // A cell size that asks for too many cells was refused only when the engine was built.
    edit_refused(
        "fountain",
        "cell_size = 0.8",
        "cell_size = 1e-9",
        "cell_size",
    );
}

#[test]
fn a_grid_whose_cell_count_overflows_u64_is_refused() {
    // Two axes of 10^30 cells each: their product wrapped to 1 and the grid was laid with
    // 4·10^9 × 4·10^9 cells over one root.
    let region = Region::Box(Aabb::new(
        Vec3::new(-1e30, -1e30, 0.0),
        Vec3::new(1e30, 1e30, 1.0),
    ));
    let params = RoiParams {
        cell_size: 1.0,
        ..RoiParams::new(8, 0.5, 0.3, 1.2).unwrap()
    };
    let e = Roi::new("huge", region, params).unwrap_err();
    assert!(
        matches!(
            e,
            SlodError::GridTooLarge {
                cells: u64::MAX,
                ..
            }
        ),
        "{e:?}"
    );
}

#[test]
fn the_unmutated_examples_run() {
    for name in FILES {
        check(&example(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

proptest! {
    // Failing cases are saved next to this file (*.proptest-regressions, kept in git) and run
    // first from then on.
    #![proptest_config(ProptestConfig {
        cases: 1024,
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource("proptest-regressions"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn a_mutated_scene_file_is_an_error_at_a_line_or_a_scene_that_runs(
        file in 0..FILES.len(),
        mutations in prop::collection::vec(mutation(), 1..4),
    ) {
        let mut text = example(FILES[file]);
        for m in &mutations {
            text = apply(&text, m);
        }
        check(&text).map_err(|e| TestCaseError::fail(format!("{e}\n--- {} mutated by {mutations:?}:\n{text}", FILES[file])))?;
    }
}
