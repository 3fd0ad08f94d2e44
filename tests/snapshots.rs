//! The snapshot format refuses what it should (issue 20): corrupted bytes, truncations,
//! foreign files and other engines' snapshots are typed errors, never a panic or a silent load.

mod common;

use common::fountain_at;
use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;
use slod::prelude::*;
use slod::scene::galaxy::{galaxy, GalaxyConfig};
use slod::snapshot::{EngineKind, SnapshotError};
use std::sync::OnceLock;

/// A small fountain's SLOD snapshot after 60 steps (made once).
fn fountain_snapshot() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let mut sim = common::fixed(&fountain_at(16, 7));
        for _ in 0..60 {
            sim.advance().unwrap();
        }
        let mut bytes = Vec::new();
        sim.save(&mut bytes).unwrap();
        bytes
    })
}

fn snapshot_error(r: slod::Result<SlodSim>) -> SnapshotError {
    match r {
        Err(SlodError::Snapshot(e)) => e,
        Err(e) => panic!("another error: {e}"),
        Ok(_) => panic!("a corrupted snapshot loaded"),
    }
}

#[test]
fn a_snapshot_names_its_engine_and_model_and_loads_whole() {
    let bytes = fountain_snapshot();
    let h = slod::snapshot::header(bytes).unwrap();
    assert_eq!(h.kind, EngineKind::FieldSlod);
    assert_eq!(h.model, Some(slod::motion::MotionModel::default()));
    // `peek` reads the header alone: the same fields from its first HEADER bytes, and a
    // shorter opening is truncated.
    let n = slod::snapshot::HEADER;
    assert_eq!(slod::snapshot::peek(bytes).unwrap(), h);
    assert_eq!(slod::snapshot::peek(&bytes[..n]).unwrap(), h);
    assert!(matches!(
        slod::snapshot::peek(&bytes[..n - 1]),
        Err(SnapshotError::Truncated { .. })
    ));
    assert!(SlodSim::load(bytes).is_ok());
}

/// The header names the scene the engine was made from (its digest), so that a snapshot named
/// with another scene is refused before it is decoded; without a scene it loads as it is.
#[test]
fn a_snapshot_named_with_another_scene_is_refused() {
    let bytes = fountain_snapshot();
    let scene = fountain_at(16, 7);
    let h = slod::snapshot::header(bytes).unwrap();
    assert_eq!(h.scene, slod::snapshot::digest(&scene));
    // The digest is the scene's, not the build's or the run's: the same scene again gives
    // it, and one changed parameter does not.
    assert_eq!(
        slod::snapshot::digest(&fountain_at(16, 7)),
        slod::snapshot::digest(&scene)
    );
    let mut other = scene.clone();
    other.dt *= 0.5;
    assert_ne!(slod::snapshot::digest(&other), h.scene);
    assert!(SlodSim::load_for(bytes, &scene).is_ok());
    assert!(SlodSim::load(bytes).is_ok());
    for named in [other, fountain_at(8, 7), fountain_at(16, 8)] {
        assert_eq!(
            snapshot_error(SlodSim::load_for(bytes, &named)),
            SnapshotError::WrongScene {
                expected: slod::snapshot::digest(&named),
                found: h.scene
            }
        );
    }
    // N-body: a galaxy snapshot named with another galaxy.
    let g = |stars| {
        galaxy(&GalaxyConfig {
            stars,
            ..GalaxyConfig::default()
        })
        .unwrap()
    };
    let sim = SlodNbody::new(
        &g(300),
        Gravity::BarnesHut(BarnesHut::new(0.5, 0.05).unwrap()),
    )
    .unwrap();
    let mut nb = Vec::new();
    sim.save(&mut nb).unwrap();
    assert!(SlodNbody::load_for(&nb[..], &g(300)).is_ok());
    assert!(matches!(
        SlodNbody::load_for(&nb[..], &g(301)),
        Err(SlodError::Snapshot(SnapshotError::WrongScene { .. }))
    ));
}

#[test]
fn foreign_files_and_other_engines_are_refused_by_name() {
    let bytes = fountain_snapshot();
    assert_eq!(
        snapshot_error(SlodSim::load(&b"not a snapshot at all"[..])),
        SnapshotError::NotASnapshot
    );
    // A field SLOD snapshot read as the baseline, or as either N-body engine.
    let wrong = |e: SlodError| match e {
        SlodError::Snapshot(SnapshotError::WrongKind { expected, found }) => {
            assert_eq!(found, EngineKind::FieldSlod);
            expected
        }
        e => panic!("{e}"),
    };
    assert_eq!(
        wrong(BaselineSim::load(bytes).unwrap_err()),
        EngineKind::FieldBaseline
    );
    assert_eq!(
        wrong(SlodNbody::load(bytes).unwrap_err()),
        EngineKind::NbodySlod
    );
    assert_eq!(
        wrong(NbodyBaseline::load(bytes).unwrap_err()),
        EngineKind::NbodyBaseline
    );
    // And the other way: a galaxy read as a fountain.
    let cfg = GalaxyConfig {
        stars: 300,
        ..GalaxyConfig::default()
    };
    let sim = SlodNbody::new(
        &galaxy(&cfg).unwrap(),
        Gravity::BarnesHut(BarnesHut::new(0.5, 0.05).unwrap()),
    )
    .unwrap();
    let mut g = Vec::new();
    sim.save(&mut g).unwrap();
    let e = snapshot_error(SlodSim::load(&g[..]));
    assert_eq!(
        e,
        SnapshotError::WrongKind {
            expected: EngineKind::FieldSlod,
            found: EngineKind::NbodySlod
        }
    );
    // A newer format version is its own error, and so are the older ones (version 1 had no
    // scene digest, version 2 no wind Jacobians).
    let now = slod::snapshot::VERSION as u8;
    for v in [now + 1, now - 1, 1] {
        let mut other = bytes.to_vec();
        other[8] = v;
        assert_eq!(
            snapshot_error(SlodSim::load(&other[..])),
            SnapshotError::Version {
                found: u16::from(v),
                supported: slod::snapshot::VERSION
            }
        );
    }
}

proptest! {
    // Failing cases are saved next to this file (tests/*.proptest-regressions, kept in git)
    // and run first from then on.
    #![proptest_config(ProptestConfig {
        cases: 64,
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource("proptest-regressions"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn flipped_bytes_are_always_an_error(flips in prop::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 1..6)) {
        let mut bytes = fountain_snapshot().to_vec();
        for (at, x) in &flips {
            let i = at.index(bytes.len());
            bytes[i] ^= x;
        }
        // Two flips of one byte can cancel: only a changed file must be refused.
        if bytes != fountain_snapshot() {
            prop_assert!(SlodSim::load(&bytes[..]).is_err());
        }
    }

    #[test]
    fn truncations_are_always_an_error(at in any::<prop::sample::Index>()) {
        let bytes = fountain_snapshot();
        let cut = at.index(bytes.len());
        let e = snapshot_error(SlodSim::load(&bytes[..cut]));
        prop_assert!(
            matches!(e, SnapshotError::Truncated { .. } | SnapshotError::NotASnapshot),
            "{e}"
        );
    }
}

#[test]
fn slod_run_resumes_a_snapshot_without_a_scene_name_and_refuses_another_engine_or_scene() {
    use std::process::Command;
    let bin = env!("CARGO_BIN_EXE_slod");
    let dir = std::env::temp_dir().join(format!("slod-snapshots-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("fountain.snap");
    let saved = Command::new(bin)
        .args(["run", "fountain", "--seconds", "0.5", "--save"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        saved.status.success(),
        "{}",
        String::from_utf8_lossy(&saved.stderr)
    );
    let resumed = Command::new(bin)
        .args(["run", "--seconds", "0.2", "--load"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    let wrong = Command::new(bin)
        .args([
            "run",
            "galaxy",
            "--stars",
            "300",
            "--seconds",
            "0.1",
            "--load",
        ])
        .arg(&file)
        .output()
        .unwrap();
    assert!(!wrong.status.success());
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(
        err.contains("field SLOD") && err.contains("N-body SLOD"),
        "{err}"
    );
    // A fountain snapshot named with the cones, or with another fountain (another seed), was
    // made from another scene: refused, where it once ran the fountain silently.
    for named in [&["cones"][..], &["fountain", "--seed", "9"][..]] {
        let out = Command::new(bin)
            .arg("run")
            .args(named)
            .args(["--seconds", "0.1", "--load"])
            .arg(&file)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{named:?} ran");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("another scene"), "{named:?}: {err}");
    }
    let same = Command::new(bin)
        .args(["run", "fountain", "--seconds", "0.1", "--load"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        same.status.success(),
        "{}",
        String::from_utf8_lossy(&same.stderr)
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `slod run --load F` with an N-body snapshot and no scene name (issue 20): it runs on by
/// itself, and resumes bit for bit: 0.1 time units, saved, then 0.05 more from the file alone,
/// end where 0.15 in one go does.
#[test]
fn slod_run_resumes_an_nbody_snapshot_without_a_scene_name_bit_for_bit() {
    use std::process::Command;
    let bin = env!("CARGO_BIN_EXE_slod");
    let dir = std::env::temp_dir().join(format!("slod-nbody-snap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (snap, whole, resumed) = (
        dir.join("g.snap"),
        dir.join("whole.bin"),
        dir.join("resumed.bin"),
    );
    // `slod run ARGS…`, which must succeed.
    let run = |args: &[&std::ffi::OsStr]| {
        let out = Command::new(bin).arg("run").args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let os = |s: &'static str| std::ffi::OsStr::new(s);
    let galaxy = ["galaxy", "--stars", "1000", "--model", "linear"].map(os);
    let seconds = |t| [os("--seconds"), os(t)];
    run(&[
        &galaxy[..],
        &seconds("0.15"),
        &[os("--positions-out"), whole.as_os_str()],
    ]
    .concat());
    run(&[
        &galaxy[..],
        &seconds("0.1"),
        &[os("--save"), snap.as_os_str()],
    ]
    .concat());
    run(&[
        &seconds("0.05")[..],
        &[
            os("--positions-out"),
            resumed.as_os_str(),
            os("--load"),
            snap.as_os_str(),
        ],
    ]
    .concat());
    assert_eq!(
        std::fs::read(&whole).unwrap(),
        std::fs::read(&resumed).unwrap(),
        "the resumed run ends elsewhere"
    );
    std::fs::remove_dir_all(&dir).ok();
}
