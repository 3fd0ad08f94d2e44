//! The governor against a synthetic clock: a plant whose frame cost is `a·clusters +
//! b·relocations + c·births` plus noise, whose clusters answer a new maximum size with a lag
//! (as a fountain's do: over a cluster's lifetime), and whose load steps up at 5 s and 10 s as
//! the fountain's streams start. No test reads the wall clock.

mod common;

use slod::governor::{FrameCost, Governor, Policy};

/// Frames per simulated second.
const FPS: usize = 60;

struct Plant {
    particles: f64,
    clusters: f64,
    frame: u64,
}

impl Plant {
    /// One frame at background size `k`: the clusters move a fifth of the way to
    /// `particles / k^0.75` each frame; ±3 % deterministic noise on the cost.
    fn frame(&mut self, k: u32) -> FrameCost {
        let target = self.particles / f64::from(k).powf(0.75);
        self.clusters += 0.2 * (target - self.clusters);
        self.frame += 1;
        let h = self.frame.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11;
        let noise = 1.0 + 0.06 * (h as f64 / (1u64 << 53) as f64 - 0.5);
        let relocations = 0.1 * self.clusters;
        let births = 200.0;
        let (cluster_ms, relocation_ms, birth_ms) =
            (0.002 * self.clusters, 0.01 * relocations, 0.001 * births);
        // The phases are measured with the same noise as the frame.
        FrameCost {
            frame_ms: (0.5 + cluster_ms + relocation_ms + birth_ms) * noise,
            clusters: self.clusters,
            relocations,
            births,
            cluster_ms: cluster_ms * noise,
            relocation_ms: relocation_ms * noise,
            birth_ms: birth_ms * noise,
        }
    }
}

/// Particles at frame `f`: 20k, then 60k from 5 s, 100k from 10 s.
fn load(f: usize) -> f64 {
    match f / FPS {
        0..5 => 20_000.0,
        5..10 => 60_000.0,
        _ => 100_000.0,
    }
}

struct Run {
    frame_ms: Vec<f64>,
    k: Vec<u32>,
}

fn run(policy: Policy, budget: f64, frames: usize) -> Run {
    run_with(policy, budget, frames, true)
}

/// `phases`: the governor sees the phase times, or (as from an engine that only reports its
/// frame time) the frame time alone.
fn run_with(policy: Policy, budget: f64, frames: usize, phases: bool) -> Run {
    let mut g = Governor::new(budget, policy, vec![4, 8], 256).unwrap();
    let mut plant = Plant {
        particles: load(0),
        clusters: load(0) / 8f64.powf(0.75),
        frame: 0,
    };
    let mut k = g.settings().max_cluster[1];
    let (mut frame_ms, mut ks) = (Vec::new(), Vec::new());
    for f in 0..frames {
        plant.particles = load(f);
        let mut c = plant.frame(k);
        if !phases {
            (c.cluster_ms, c.relocation_ms, c.birth_ms) = (0.0, 0.0, 0.0);
        }
        frame_ms.push(c.frame_ms);
        ks.push(k);
        let s = g.observe(&c);
        // The same percentage for every ROI.
        assert!(
            (f64::from(s.max_cluster[0]) - f64::from(s.max_cluster[1]) / 2.0).abs() <= 1.0,
            "{:?}",
            s.max_cluster
        );
        k = s.max_cluster[1];
    }
    Run { frame_ms, k: ks }
}

/// Frames after `start` until every frame up to `end` lies within 0.6–1.1 of the budget.
fn settling(r: &Run, budget: f64, start: usize, end: usize) -> usize {
    let ok = |f: usize| r.frame_ms[f] <= 1.1 * budget && r.frame_ms[f] >= 0.6 * budget;
    let last_bad = (start..end).rev().find(|&f| !ok(f));
    last_bad.map_or(0, |f| f + 1 - start)
}

const BUDGET: f64 = 25.0;

#[test]
fn the_model_policy_settles_within_15_frames_of_each_load_step_and_holds() {
    let r = run(Policy::Model, BUDGET, 15 * FPS);
    for (start, end) in [(5 * FPS, 10 * FPS), (10 * FPS, 15 * FPS)] {
        let s = settling(&r, BUDGET, start, end);
        assert!(s <= 15, "settles in {s} frames after frame {start}");
        // Steady state: the last two seconds of the segment.
        let tail = &r.k[end - 2 * FPS..end];
        let (lo, hi) = (tail.iter().min().unwrap(), tail.iter().max().unwrap());
        assert!(hi - lo <= 4, "oscillates {lo}..{hi}");
        let over = r.frame_ms[start + 15..end]
            .iter()
            .filter(|&&t| t > 1.1 * BUDGET)
            .count();
        assert_eq!(over, 0, "frames over 1.1 B after settling");
    }
}

#[test]
fn the_model_policy_settles_no_slower_than_the_paper_policy() {
    let (m, p) = (
        run(Policy::Model, BUDGET, 15 * FPS),
        run(Policy::Paper, BUDGET, 15 * FPS),
    );
    for (start, end) in [(5 * FPS, 10 * FPS), (10 * FPS, 15 * FPS)] {
        let (sm, sp) = (
            settling(&m, BUDGET, start, end),
            settling(&p, BUDGET, start, end),
        );
        eprintln!("after frame {start}: model settles in {sm} frames, paper in {sp}");
        assert!(sm <= sp, "model {sm}, paper {sp}");
        // Both hold the budget in the end.
        assert!(m.frame_ms[end - 1] <= 1.1 * BUDGET && p.frame_ms[end - 1] <= 1.1 * BUDGET);
    }
}

#[test]
fn with_the_frame_time_alone_the_model_policy_still_holds_the_budget() {
    let r = run_with(Policy::Model, BUDGET, 15 * FPS, false);
    for (start, end) in [(5 * FPS, 10 * FPS), (10 * FPS, 15 * FPS)] {
        let s = settling(&r, BUDGET, start, end);
        eprintln!("frame time alone: settles in {s} frames after frame {start}");
        assert!(s <= 30, "settles in {s} frames after frame {start}");
    }
}

#[test]
fn the_paper_policy_moves_one_step_a_frame_and_escalates_at_its_cap() {
    let mut g = Governor::new(1.0, Policy::Paper, vec![8], 10).unwrap();
    let slow = FrameCost {
        frame_ms: 5.0,
        ..Default::default()
    };
    let mut sizes = Vec::new();
    for _ in 0..40 {
        sizes.push(g.observe(&slow).max_cluster[0]);
    }
    assert_eq!(&sizes[..3], &[9, 10, 10]);
    // 30 frames at the cap, still over: the breadth grows by a quarter.
    assert_eq!(g.settings().breadth_scale, 1.25);
    let fast = FrameCost {
        frame_ms: 0.1,
        ..Default::default()
    };
    // The 95th percentile of the last 20 frames (all at size 10) must fall first: 19 fast
    // frames leave one slow one, which it lets through. After the change the window starts
    // afresh, and the fast frames (no spread) take the size down one a frame.
    let down: Vec<u32> = (0..21).map(|_| g.observe(&fast).max_cluster[0]).collect();
    assert_eq!(&down[..18], &[10; 18]);
    assert_eq!(&down[18..], &[9, 8, 7]);
}

/// Frames whose every tenth step is slow (a periodic pass over the clusters, as the linear
/// model's top-down pass was): `spike` times the cluster part of the cost.
fn spiky(policy: Policy, budget: f64, frames: usize, spike: f64) -> Run {
    let mut g = Governor::new(budget, policy, vec![4, 8], 256).unwrap();
    let particles = 60_000.0;
    let mut clusters = particles / 8f64.powf(0.75);
    let mut k = g.settings().max_cluster[1];
    let (mut frame_ms, mut ks) = (Vec::new(), Vec::new());
    for f in 0..frames {
        clusters += 0.2 * (particles / f64::from(k).powf(0.75) - clusters);
        let slow = if f % 10 == 9 { spike } else { 1.0 };
        let cluster_ms = 0.002 * clusters * slow;
        let c = FrameCost {
            frame_ms: 0.5 + cluster_ms,
            clusters,
            cluster_ms,
            ..Default::default()
        };
        frame_ms.push(c.frame_ms);
        ks.push(k);
        k = g.observe(&c).max_cluster[1];
    }
    Run { frame_ms, k: ks }
}

#[test]
fn both_policies_hold_the_95th_percentile_not_the_mean() {
    // A slow step every tenth frame, 4× the cluster part: holding the mean at the budget would
    // put every tenth frame far over it (10 % of frames, more than the 5 % a 95th percentile
    // allows).
    for policy in [Policy::Model, Policy::Paper] {
        let r = spiky(policy, BUDGET, 20 * FPS, 4.0);
        let tail = &r.frame_ms[10 * FPS..];
        let within = tail.iter().filter(|&&t| t <= 1.1 * BUDGET).count();
        let mean = tail.iter().sum::<f64>() / tail.len() as f64;
        eprintln!(
            "{policy}: {within} of {} frames within 1.1 B, mean {mean:.2} ms, sizes {:?}",
            tail.len(),
            &r.k[r.k.len() - 12..]
        );
        assert!(
            within as f64 >= 0.95 * tail.len() as f64,
            "{policy}: {within} of {}",
            tail.len()
        );
        // The slow frames are held, so the typical one sits well under the budget.
        assert!(mean < 0.8 * BUDGET, "{policy}: mean {mean}");
    }
}

#[test]
fn bad_budgets_and_sizes_are_errors_and_bad_frames_are_ignored() {
    assert!(Governor::new(f64::NAN, Policy::Model, vec![8], 64).is_err());
    assert!(Governor::new(-1.0, Policy::Model, vec![8], 64).is_err());
    assert!(Governor::new(10.0, Policy::Model, vec![], 64).is_err());
    assert!(Governor::new(10.0, Policy::Model, vec![0], 64).is_err());
    let mut g = Governor::new(10.0, Policy::Model, vec![8], 64).unwrap();
    let before = g.settings();
    let nan = FrameCost {
        frame_ms: f64::NAN,
        ..Default::default()
    };
    assert_eq!(g.observe(&nan), before);
    assert!(g.set_budget_ms(0.0).is_err());
    assert!("fast".parse::<Policy>().is_err());
    assert_eq!("paper".parse::<Policy>().unwrap(), Policy::Paper);
}

#[test]
fn an_escalation_grows_breadths_at_once_and_relays_one_grid_a_frame() {
    use slod::governor::Settings;
    use slod::prelude::*;
    let scene = fountain(&FountainConfig::default()).unwrap();
    let mut sim = common::fixed(&scene);
    let n = scene.rois.len();
    let base: Vec<RoiParams> = (0..n).map(|r| sim.roi_params(r).unwrap()).collect();
    let grown = Settings {
        max_cluster: base.iter().map(|p| p.max_cluster).collect(),
        breadth_scale: 1.25,
    };
    for frame in 1..=n {
        sim.advance().unwrap();
        sim.apply_governor(&base, &grown).unwrap();
        let now: Vec<RoiParams> = (0..n).map(|r| sim.roi_params(r).unwrap()).collect();
        for (b, p) in base.iter().zip(&now) {
            assert_eq!(p.max_breadth, b.max_breadth * 1.25);
        }
        let relaid = base
            .iter()
            .zip(&now)
            .filter(|(b, p)| p.cell_size == b.cell_size * 1.25)
            .count();
        assert_eq!(relaid, frame, "one more grid relaid each frame");
        sim.check_invariants().unwrap();
    }
}
