//! `slod run` keeps what its summary needs, not a record of every step (issue 20): the heap's
//! peak during a long run is about that of a short one, with `--json` records streamed to
//! the file. Heap bytes are counted by this test binary's allocator (one test, so nothing
//! else allocates meanwhile), not taken from the wall clock or the machine's RSS.

use slod::compare::run::{self, FieldRun, NbodyRun};
use slod::compare::scenes::{self, field_scene, FieldArgs, FieldKind, Kind, SceneArgs};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

/// The system allocator, counting the bytes live and their peak.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call forwards to `System` unchanged; the counters are only statistics.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded as given.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = LIVE.fetch_add(layout.size(), Relaxed) + layout.size();
            PEAK.fetch_max(now, Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded as given.
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new: usize) -> *mut u8 {
        // SAFETY: forwarded as given.
        let p = unsafe { System.realloc(ptr, layout, new) };
        if !p.is_null() {
            LIVE.fetch_sub(layout.size(), Relaxed);
            let now = LIVE.fetch_add(new, Relaxed) + new;
            PEAK.fetch_max(now, Relaxed);
        }
        p
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// The heap's peak while `f` runs, above what was live when it started.
fn peak_during(f: impl FnOnce()) -> usize {
    let before = LIVE.load(Relaxed);
    PEAK.store(before, Relaxed);
    f();
    PEAK.load(Relaxed) - before
}

fn json_path(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!(
        "slod-run-memory-{}-{name}.json",
        std::process::id()
    ))
}

/// The frames in a `--json` file (it parses as one array).
fn frames_in(path: &std::path::Path) -> usize {
    let text = std::fs::read_to_string(path).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).expect("the JSON file parses");
    let _ = std::fs::remove_file(path);
    v.as_array().expect("an array of frames").len()
}

#[test]
fn a_long_run_peaks_at_about_the_memory_of_a_short_one() {
    // The paper fountain, clustered as configured (`auto` decides on measured times, which
    // would make the two runs' structures differ), 20 s against 300 s: 18,000 frames, which
    // kept as records would be about 5 MB.
    let scene = field_scene(&FieldArgs::new(FieldKind::Fountain)).unwrap();
    let field = |seconds: f64, name: &str| {
        let path = json_path(name);
        let how = FieldRun {
            no_auto: true,
            seconds,
            json: Some(path.clone()),
            ..FieldRun::default()
        };
        let peak = peak_during(|| run::field(&scene, "fountain", &how).unwrap());
        assert_eq!(frames_in(&path), (seconds * 60.0).round() as usize);
        peak
    };
    let (short, long) = (field(20.0, "short"), field(300.0, "long"));
    println!("fountain heap peak: 20 s {short} B, 300 s {long} B");
    assert!(
        long as f64 <= 1.25 * short as f64,
        "the fountain's heap peaked at {long} B over 300 s, {short} B over 20 s"
    );

    // A small Plummer sphere: 2,000 steps against 20,000 (past the exact step times).
    let mut a = SceneArgs::new(Kind::Plummer);
    a.stars = 300;
    let sc = scenes::scene(&a, a.max_cluster).unwrap();
    let nbody = |seconds: f64, name: &str| {
        let path = json_path(name);
        let how = NbodyRun {
            theta: 0.5,
            seconds,
            energy_every: Some(0.0),
            json: Some(path.clone()),
            ..NbodyRun::default()
        };
        let peak = peak_during(|| run::nbody(&sc, "plummer", &how).unwrap());
        assert_eq!(frames_in(&path), (seconds / sc.dt).round() as usize);
        peak
    };
    let (short, long) = (nbody(2.0, "nbody-short"), nbody(20.0, "nbody-long"));
    println!("plummer heap peak: 2,000 steps {short} B, 20,000 steps {long} B");
    assert!(
        long as f64 <= 1.25 * short as f64,
        "the Plummer run's heap peaked at {long} B over 20,000 steps, {short} B over 2,000"
    );
}
