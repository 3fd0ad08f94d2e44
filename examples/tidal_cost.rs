//! What tidal tensors cost (the linear motion model under self-gravity): Barnes-Hut
//! accelerations alone against accelerations plus tidal tensors from the same walk, on a
//! Plummer sphere (seed 1, ε = 0.01, θ = 0.5, monopoles), the two alternated 9 times; force
//! time (build excluded) per interaction, medians.
//!
//! ```sh
//! cargo run --release --example tidal_cost
//! ```

use slod::dynamics::gravity::{BarnesHut, Bodies, TidalOut};
use slod::scene::plummer::plummer_states;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> slod::Result<()> {
    println!("| N | ns an interaction, acceleration | with tidal tensor | ratio |");
    println!("|---|---|---|---|");
    for n in [10_000usize, 100_000] {
        let (p, _) = plummer_states(n, 1);
        let pos: [Vec<f64>; 3] = std::array::from_fn(|a| p.iter().map(|q| q[a]).collect());
        let m = vec![1.0 / n as f64; n];
        let b = Bodies::new([&pos[0], &pos[1], &pos[2]], &m);
        // Clusters of radius 0.05: the smoothing the linear model would pass.
        let h2 = vec![0.0025; n];
        let mut bh = BarnesHut::new(0.5, 0.01)?;
        let mut acc = [vec![], vec![], vec![]];
        let mut tidal: [Vec<f64>; 6] = Default::default();
        let mut conc = Vec::new();
        let (mut plain, mut with) = (Vec::new(), Vec::new());
        for _ in 0..9 {
            let f = bh.accelerations(b, &mut acc)?;
            plain.push(f.force_ms * 1e6 / f.interactions as f64);
            let out = TidalOut {
                out: &mut tidal,
                concentration: &mut conc,
                smoothing2: &h2,
                wanted: None,
            };
            let f = bh.accelerations_tidal(b, &mut acc, Some(out))?;
            with.push(f.force_ms * 1e6 / f.interactions as f64);
        }
        let (a, t) = (median(plain), median(with));
        println!("| {n} | {a:.3} | {t:.3} | {:.2} |", t / a);
    }
    Ok(())
}
