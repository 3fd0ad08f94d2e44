//! The C ABI under random call sequences (issue 20): creation from good, bad and garbage scene
//! text and files, steps with any `dt`, reads into buffers of every size (too small, exact,
//! larger, null), ROI boxes, emitters and cameras with any index and value, saves and loads of
//! good and corrupted files, frees, and null for every pointer argument. Every call returns a
//! status among the documented ones, never `SLOD_STATUS_PANIC`; a failed one leaves a
//! message; a buffer too small reports the count it needs, which then fits. Pointers passed
//! are valid or null, never dangling (a freed simulation is not used again): that is the
//! caller's part of the contract. The ABI takes no enum arguments, so "bad enums" are the
//! integer arguments that select things (ROI, emitter, follow index) out of range.

use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;
use slod_c::*;
use std::ffi::{CStr, CString};
use std::path::PathBuf;
use std::ptr;

fn example(name: &str) -> String {
    std::fs::read_to_string(format!(
        "{}/../examples/scenes/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

/// Scene texts to create from: small working scenes, and broken ones.
fn scenes() -> Vec<String> {
    let fountain = example("fountain");
    vec![
        fountain.clone(),
        example("cones"),
        example("storm"),
        "name = \"p\"\n[plummer]\nbodies = 200\n".into(),
        example("galaxy").replace("stars = 100000", "stars = 400"),
        fountain.replacen("dt = 0.016666668", "dt = \"fast\"", 1),
        fountain.replacen("speed = 9.5", "speed = 1e30", 1),
        "name = \"p\"\n[plummer]\nbodies = 100000000000\n".into(),
        "not toml at all [[[".into(),
        String::new(),
        fountain[..fountain.len() / 2].to_string(),
    ]
}

/// Which sim a call gets: one of the live ones (by index, mod the count), or null.
#[derive(Debug, Clone, Copy)]
enum Target {
    Live(usize),
    Null,
}

/// A pointer argument: valid, or null.
#[derive(Debug, Clone, Copy)]
enum Ptr {
    Valid,
    Null,
}

/// A buffer: its length, the capacity passed (at most the length: a larger one would be a lie
/// about memory the callee may write), or a null pointer with any capacity.
#[derive(Debug, Clone, Copy)]
enum Buffer {
    /// `len` elements, capacity `len - short` (clamped at 0).
    Sized { len: usize, short: usize },
    /// Exactly as large as the last reported need, plus `extra`.
    Needed { extra: usize },
    /// A null pointer with this capacity.
    Null(usize),
}

#[derive(Debug, Clone)]
enum Call {
    FromToml {
        scene: usize,
        out: Ptr,
    },
    FromFile {
        scene: usize,
        out: Ptr,
        path: Ptr,
    },
    FromMissingFile,
    Free(Target),
    Step(Target, f64),
    Advance(Target),
    Info(Target, Ptr),
    Positions(Target, Buffer, Ptr),
    Composition(Target, [Buffer; 3], [Ptr; 3]),
    RoiBox(Target, usize, [f32; 6], [Ptr; 2]),
    Emitter(Target, usize, [f32; 3], i64, Ptr),
    Camera(Target, usize, [f32; 6], [f32; 4], [Ptr; 2]),
    Save(Target, Ptr),
    /// Load the last save, or a corrupted copy of it (a byte flipped at this index, or the
    /// file cut there).
    Load {
        flip: Option<usize>,
        cut: Option<usize>,
        out: Ptr,
    },
}

fn ptr_arg() -> impl Strategy<Value = Ptr> {
    prop_oneof![6 => Just(Ptr::Valid), 1 => Just(Ptr::Null)]
}

fn target() -> impl Strategy<Value = Target> {
    prop_oneof![8 => any::<usize>().prop_map(Target::Live), 1 => Just(Target::Null)]
}

fn buffer() -> impl Strategy<Value = Buffer> {
    prop_oneof![
        (0usize..5_000, 0usize..4).prop_map(|(len, short)| Buffer::Sized { len, short }),
        (0usize..3).prop_map(|extra| Buffer::Needed { extra }),
        prop_oneof![Just(0usize), Just(3), Just(usize::MAX)].prop_map(Buffer::Null),
    ]
}

/// Any `f64`, the edge cases often.
fn float64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => 1e-4f64..0.1,
        1 => prop_oneof![
            Just(0.0),
            Just(-1.0),
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(1e-60),
            Just(1e9),
            Just(1e300),
            Just(2.0)
        ],
        1 => any::<f64>(),
    ]
}

/// Any `f32`, the edge cases often.
fn float32() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -10.0f32..10.0,
        1 => prop_oneof![Just(0.0f32), Just(f32::NAN), Just(f32::INFINITY), Just(-1e30), Just(3e38)],
        1 => any::<f32>(),
    ]
}

/// Any index, small ones (valid and just past the end) often.
fn index() -> impl Strategy<Value = usize> {
    prop_oneof![4 => 0usize..6, 1 => Just(usize::MAX), 1 => Just(usize::MAX - 1), 1 => any::<usize>()]
}

fn call() -> impl Strategy<Value = Call> {
    let n = scenes().len();
    prop_oneof![
        3 => (0..n, ptr_arg()).prop_map(|(scene, out)| Call::FromToml { scene, out }),
        1 => (0..n, ptr_arg(), ptr_arg()).prop_map(|(scene, out, path)| Call::FromFile { scene, out, path }),
        1 => Just(Call::FromMissingFile),
        1 => target().prop_map(Call::Free),
        4 => (target(), float64()).prop_map(|(t, dt)| Call::Step(t, dt)),
        3 => target().prop_map(Call::Advance),
        1 => (target(), ptr_arg()).prop_map(|(t, p)| Call::Info(t, p)),
        3 => (target(), buffer(), ptr_arg()).prop_map(|(t, b, w)| Call::Positions(t, b, w)),
        2 => (target(), [buffer(), buffer(), buffer()], [ptr_arg(), ptr_arg(), ptr_arg()])
            .prop_map(|(t, b, w)| Call::Composition(t, b, w)),
        2 => (target(), index(), prop::array::uniform6(float32()), [ptr_arg(), ptr_arg()])
            .prop_map(|(t, r, v, p)| Call::RoiBox(t, r, v, p)),
        2 => (target(), index(), prop::array::uniform3(float32()), prop_oneof![-2i64..6, Just(i64::MAX), Just(i64::MIN)], ptr_arg())
            .prop_map(|(t, e, v, f, p)| Call::Emitter(t, e, v, f, p)),
        2 => (target(), index(), prop::array::uniform6(float32()), prop::array::uniform4(float32()), [ptr_arg(), ptr_arg()])
            .prop_map(|(t, r, v, w, p)| Call::Camera(t, r, v, w, p)),
        1 => (target(), ptr_arg()).prop_map(|(t, p)| Call::Save(t, p)),
        1 => (prop::option::of(any::<usize>()), prop::option::of(any::<usize>()), ptr_arg())
            .prop_map(|(flip, cut, out)| Call::Load { flip, cut, out }),
    ]
}

fn last_error() -> String {
    // SAFETY: the library returns a NUL-terminated string valid until the next call.
    unsafe { CStr::from_ptr(slod_last_error()) }
        .to_string_lossy()
        .into_owned()
}

/// The run's state: live simulations, the last need a buffer reported, files.
struct Harness {
    sims: Vec<*mut SlodSim>,
    need: usize,
    dir: PathBuf,
    saved: Option<Vec<u8>>,
}

impl Drop for Harness {
    fn drop(&mut self) {
        for &s in &self.sims {
            // SAFETY: each pointer came from the library and is freed once.
            unsafe { slod_sim_free(s) };
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn c(s: &str) -> CString {
    CString::new(s.replace('\0', " ")).unwrap()
}

impl Harness {
    fn new(case: u64) -> Self {
        let dir =
            std::env::temp_dir().join(format!("slod-capi-fuzz-{}-{case}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self {
            sims: Vec::new(),
            need: 0,
            dir,
            saved: None,
        }
    }

    fn sim(&self, t: Target) -> *mut SlodSim {
        match t {
            Target::Live(k) if !self.sims.is_empty() => self.sims[k % self.sims.len()],
            _ => ptr::null_mut(),
        }
    }

    /// Keeps a simulation a creation call made.
    fn made(&mut self, status: SlodStatus, out: *mut SlodSim) -> Result<(), String> {
        match (status, out.is_null()) {
            (SlodStatus::Ok, false) => {
                self.sims.push(out);
                Ok(())
            }
            (SlodStatus::Ok, true) => Err("Ok but no simulation".into()),
            (_, false) => Err(format!("{status:?} but a simulation was made")),
            (_, true) => Ok(()),
        }
    }

    fn len_of(&self, b: Buffer) -> (usize, usize) {
        match b {
            Buffer::Sized { len, short } => (len, len.saturating_sub(short)),
            Buffer::Needed { extra } => (self.need + extra, self.need + extra),
            Buffer::Null(cap) => (0, cap),
        }
    }

    /// Runs one call; returns its status (checked against what the call allows).
    fn run(&mut self, call: &Call) -> Result<SlodStatus, String> {
        let p3 = |v: &[f32], p: Ptr| match p {
            Ptr::Valid => v.as_ptr(),
            Ptr::Null => ptr::null(),
        };
        // SAFETY: every pointer passed below is null or valid for what the call reads or
        // writes (buffers hold at least the capacity passed); simulations are live.
        let status = unsafe {
            match call {
                Call::FromToml { scene, out } => {
                    let text = c(&scenes()[*scene]);
                    let mut sim = ptr::null_mut();
                    let o = match out {
                        Ptr::Valid => &mut sim as *mut _,
                        Ptr::Null => ptr::null_mut(),
                    };
                    let s = slod_sim_from_toml(text.as_ptr(), o);
                    self.made(s, sim)?;
                    s
                }
                Call::FromFile { scene, out, path } => {
                    let file = self.dir.join(format!("scene-{scene}.toml"));
                    std::fs::write(&file, &scenes()[*scene]).unwrap();
                    let file = c(&file.display().to_string());
                    let mut sim = ptr::null_mut();
                    let o = match out {
                        Ptr::Valid => &mut sim as *mut _,
                        Ptr::Null => ptr::null_mut(),
                    };
                    let p = match path {
                        Ptr::Valid => file.as_ptr(),
                        Ptr::Null => ptr::null(),
                    };
                    let s = slod_sim_from_file(p, o);
                    self.made(s, sim)?;
                    s
                }
                Call::FromMissingFile => {
                    let mut sim = ptr::null_mut();
                    let s =
                        slod_sim_from_file(c("/nonexistent/slod/scene.toml").as_ptr(), &mut sim);
                    if s != SlodStatus::Io {
                        return Err(format!("a missing file gave {s:?}"));
                    }
                    self.made(s, sim)?;
                    s
                }
                Call::Free(t) => {
                    let sim = self.sim(*t);
                    self.sims.retain(|&s| s != sim);
                    slod_sim_free(sim);
                    SlodStatus::Ok
                }
                Call::Step(t, dt) => {
                    let s = slod_sim_step(self.sim(*t), *dt);
                    let ok = dt.is_finite() && *dt > 0.0;
                    if s == SlodStatus::Ok && !ok {
                        return Err(format!("step({dt}) worked"));
                    }
                    s
                }
                Call::Advance(t) => slod_sim_advance(self.sim(*t)),
                Call::Info(t, p) => {
                    let mut info = SlodStepInfo::default();
                    let o = match p {
                        Ptr::Valid => &mut info as *mut _,
                        Ptr::Null => ptr::null_mut(),
                    };
                    slod_sim_info(self.sim(*t), o)
                }
                Call::Positions(t, b, w) => {
                    let (len, cap) = self.len_of(*b);
                    let mut buf = vec![0f32; len];
                    let dst = if matches!(b, Buffer::Null(_)) {
                        ptr::null_mut()
                    } else {
                        buf.as_mut_ptr()
                    };
                    let mut written = usize::MAX;
                    let wp = match w {
                        Ptr::Valid => &mut written as *mut _,
                        Ptr::Null => ptr::null_mut(),
                    };
                    let s = slod_sim_positions(self.sim(*t), dst, cap, wp);
                    if matches!(w, Ptr::Valid) && s != SlodStatus::NullArgument {
                        if written == usize::MAX || written % 3 != 0 {
                            return Err(format!("{s:?} wrote a count of {written}"));
                        }
                        self.need = written;
                        if (s == SlodStatus::BufferTooSmall) != (written > cap) {
                            return Err(format!("{s:?} with {written} needed, capacity {cap}"));
                        }
                        if s == SlodStatus::Ok && buf.iter().take(written).any(|x| !x.is_finite()) {
                            return Err("a non-finite position".into());
                        }
                    }
                    s
                }
                Call::Composition(t, bs, ws) => {
                    let [(l0, c0), (l1, c1), (l2, c2)] = bs.map(|b| self.len_of(b));
                    let (mut f, mut o, mut k) = (vec![0f32; l0], vec![0f32; l1], vec![0u32; l2]);
                    let null_f = matches!(bs[0], Buffer::Null(_));
                    let null_o = matches!(bs[1], Buffer::Null(_));
                    let null_k = matches!(bs[2], Buffer::Null(_));
                    let mut wr = [0usize; 3];
                    let [w0, w1, w2] = wr.each_mut().map(|w| w as *mut usize);
                    let pick = |p: Ptr, w: *mut usize| match p {
                        Ptr::Valid => w,
                        Ptr::Null => ptr::null_mut(),
                    };
                    slod_sim_composition(
                        self.sim(*t),
                        if null_f {
                            ptr::null_mut()
                        } else {
                            f.as_mut_ptr()
                        },
                        c0,
                        pick(ws[0], w0),
                        if null_o {
                            ptr::null_mut()
                        } else {
                            o.as_mut_ptr()
                        },
                        c1,
                        pick(ws[1], w1),
                        if null_k {
                            ptr::null_mut()
                        } else {
                            k.as_mut_ptr()
                        },
                        c2,
                        pick(ws[2], w2),
                    )
                }
                Call::RoiBox(t, r, v, ps) => {
                    slod_sim_set_roi_box(self.sim(*t), *r, p3(&v[..3], ps[0]), p3(&v[3..], ps[1]))
                }
                Call::Emitter(t, e, v, follow, p) => {
                    slod_sim_set_emitter_position(self.sim(*t), *e, p3(v, *p), *follow)
                }
                Call::Camera(t, r, v, w, ps) => slod_sim_set_camera(
                    self.sim(*t),
                    *r,
                    p3(&v[..3], ps[0]),
                    p3(&v[3..], ps[1]),
                    w[0],
                    w[1],
                    w[2],
                    w[3],
                ),
                Call::Save(t, p) => {
                    let file = self.dir.join("saved.snapshot");
                    let path = c(&file.display().to_string());
                    let pp = match p {
                        Ptr::Valid => path.as_ptr(),
                        Ptr::Null => ptr::null(),
                    };
                    let s = slod_sim_save(self.sim(*t), pp);
                    if s == SlodStatus::Ok {
                        self.saved = Some(std::fs::read(&file).unwrap());
                    }
                    s
                }
                Call::Load { flip, cut, out } => {
                    let mut bytes = self.saved.clone().unwrap_or_default();
                    if let (Some(i), false) = (flip, bytes.is_empty()) {
                        let n = bytes.len();
                        bytes[i % n] ^= 0x5a;
                    }
                    if let (Some(i), false) = (cut, bytes.is_empty()) {
                        bytes.truncate(i % bytes.len());
                    }
                    let file = self.dir.join("load.snapshot");
                    std::fs::write(&file, &bytes).unwrap();
                    let path = c(&file.display().to_string());
                    let mut sim = ptr::null_mut();
                    let o = match out {
                        Ptr::Valid => &mut sim as *mut _,
                        Ptr::Null => ptr::null_mut(),
                    };
                    let s = slod_sim_load(path.as_ptr(), o);
                    // A flipped byte (CRC-32 catches every one), a cut, or no save yet: the
                    // file is refused as a snapshot, never loaded.
                    let corrupted = bytes.is_empty() || flip.is_some() || cut.is_some();
                    if matches!(out, Ptr::Valid) {
                        let want = if corrupted {
                            SlodStatus::BadSnapshot
                        } else {
                            SlodStatus::Ok
                        };
                        if s != want {
                            return Err(format!(
                                "load (flip {flip:?}, cut {cut:?}) gave {s:?}, not {want:?}: {}",
                                last_error()
                            ));
                        }
                    }
                    self.made(s, sim)?;
                    s
                }
            }
        };
        Ok(status)
    }
}

proptest! {
    // Failing cases are saved next to this file (*.proptest-regressions, kept in git) and run
    // first from then on.
    #![proptest_config(ProptestConfig {
        cases: 512,
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource("proptest-regressions"))),
        ..ProptestConfig::default()
    })]

    #[test]
    fn random_call_sequences_give_status_codes_never_a_crash(calls in prop::collection::vec(call(), 1..48), case in any::<u64>()) {
        let mut h = Harness::new(case);
        for (i, call) in calls.iter().enumerate() {
            let s = h.run(call).map_err(|e| TestCaseError::fail(format!("call {i}: {call:?}: {e}")))?;
            prop_assert!(s != SlodStatus::Panic, "call {i}: {call:?} panicked: {}", last_error());
            if s != SlodStatus::Ok {
                prop_assert!(!last_error().is_empty(), "call {i}: {call:?}: {s:?} without a message");
            }
        }
    }
}

/// The fuzzer reaches every status but a panic, so the property above is not vacuous.
#[test]
fn the_fuzzer_reaches_every_status_but_a_panic() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let mut seen = std::collections::BTreeSet::new();
    for case in 0..64 {
        let calls = prop::collection::vec(call(), 48)
            .new_tree(&mut runner)
            .unwrap()
            .current();
        let mut h = Harness::new(1_000 + case);
        for call in &calls {
            let s = h.run(call).unwrap();
            assert_ne!(s, SlodStatus::Panic, "{call:?}: {}", last_error());
            seen.insert(s as u32);
        }
    }
    let all = [
        SlodStatus::Ok,
        SlodStatus::NullArgument,
        SlodStatus::Invalid,
        SlodStatus::BufferTooSmall,
        SlodStatus::Unsupported,
        SlodStatus::Io,
        SlodStatus::BadSnapshot,
    ];
    for s in all {
        assert!(
            seen.contains(&(s as u32)),
            "{s:?} never came back: {seen:?}"
        );
    }
}

#[test]
fn a_camera_at_the_largest_roi_index_is_refused_not_wrapped() {
    // `first + 2` overflowed usize: a panic in a debug build (SLOD_STATUS_PANIC), and in a
    // release build a wrap past the check.
    let text = c(&example("fountain"));
    let mut sim = ptr::null_mut();
    let (eye, target) = ([0f32, 2.0, 8.0], [0f32, 2.0, 0.0]);
    // SAFETY: valid pointers throughout; the simulation is freed once.
    unsafe {
        assert_eq!(slod_sim_from_toml(text.as_ptr(), &mut sim), SlodStatus::Ok);
        for first in [usize::MAX, usize::MAX - 1, usize::MAX - 2, 3, 99] {
            let s = slod_sim_set_camera(
                sim,
                first,
                eye.as_ptr(),
                target.as_ptr(),
                0.8,
                1.5,
                0.1,
                30.0,
            );
            assert_eq!(
                s,
                SlodStatus::Invalid,
                "first ROI {first}: {}",
                last_error()
            );
        }
        slod_sim_free(sim);
    }
}

#[test]
fn a_huge_nbody_step_is_refused_not_a_nan_state() {
    // A step of 3·10^43 time units said Ok and left every body at NaN.
    let text = c("name = \"p\"\n[plummer]\nbodies = 200\n");
    let mut sim = ptr::null_mut();
    let mut xyz = vec![0f32; 600];
    let mut n = 0;
    // SAFETY: valid pointers; the buffer holds 600 floats; freed once.
    unsafe {
        assert_eq!(slod_sim_from_toml(text.as_ptr(), &mut sim), SlodStatus::Ok);
        assert_eq!(slod_sim_step(sim, 3.2e43), SlodStatus::Invalid);
        assert_eq!(slod_sim_step(sim, 2.0), SlodStatus::Invalid);
        assert_eq!(slod_sim_step(sim, 1e-3), SlodStatus::Ok);
        let s = slod_sim_positions(sim, xyz.as_mut_ptr(), xyz.len(), &mut n);
        assert_eq!((s, n), (SlodStatus::Ok, 600));
        assert!(xyz.iter().all(|x| x.is_finite()));
        slod_sim_free(sim);
    }
}

#[test]
fn a_step_of_a_billion_seconds_is_refused_not_an_abort() {
    // It asked the fountain's emitter for 28 GB of births and the process aborted.
    let text = c(&example("fountain"));
    let mut sim = ptr::null_mut();
    // SAFETY: valid pointers; freed once.
    unsafe {
        assert_eq!(slod_sim_from_toml(text.as_ptr(), &mut sim), SlodStatus::Ok);
        assert_eq!(slod_sim_step(sim, 1e9), SlodStatus::Invalid);
        assert!(last_error().contains("dt"), "{}", last_error());
        assert_eq!(slod_sim_step(sim, 1.0 / 60.0), SlodStatus::Ok);
        slod_sim_free(sim);
    }
}
