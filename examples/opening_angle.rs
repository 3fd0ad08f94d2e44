//! Barnes-Hut's speed against its force error: one force evaluation on a Plummer sphere
//! (seed 1, ε = 0.01) at N = 10⁴ and 10⁵, monopoles only and with quadrupoles, for several
//! opening angles θ; error against direct `f64` summation; median of 7 evaluations.
//!
//! ```sh
//! cargo run --release --example opening_angle
//! ```

use slod::dynamics::gravity::{BarnesHut, Bodies, DirectSum};
use slod::metrics::force_error;
use slod::scene::plummer::plummer_states;
use std::time::Instant;

fn main() -> slod::Result<()> {
    println!(
        "| N | moments | θ | ms (median of 7) | RMS force error | p99 | interactions a body |"
    );
    println!("|---|---|---|---|---|---|---|");
    for n in [10_000usize, 100_000] {
        let (p, _) = plummer_states(n, 1);
        let pos: [Vec<f64>; 3] = std::array::from_fn(|a| p.iter().map(|q| q[a]).collect());
        let m = vec![1.0 / n as f64; n];
        let b = Bodies::new([&pos[0], &pos[1], &pos[2]], &m);
        let mut exact = [vec![], vec![], vec![]];
        DirectSum::new(0.01)?.accelerations(b, &mut exact)?;
        for quad in [false, true] {
            for theta in [0.3, 0.5, 0.7, 0.9] {
                let mut bh = BarnesHut::new(theta, 0.01)?.with_quadrupoles(quad);
                let mut a = [vec![], vec![], vec![]];
                let mut times = Vec::new();
                let mut interactions = 0;
                for _ in 0..7 {
                    let t = Instant::now();
                    interactions = bh.accelerations(b, &mut a)?.interactions;
                    times.push(t.elapsed().as_secs_f64() * 1e3);
                }
                times.sort_by(f64::total_cmp);
                let e = force_error(&a, &exact);
                println!(
                    "| {n} | {} | {theta} | {:.1} | {:.2e} | {:.2e} | {:.0} |",
                    if quad { "quadrupole" } else { "monopole" },
                    times[3],
                    e.rms,
                    e.p99,
                    interactions as f64 / n as f64
                );
            }
        }
    }
    Ok(())
}
