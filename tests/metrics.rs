//! Every error metric: zero for identical states, the known value for hand-made pairs (a shifted
//! copy, a disjoint copy, a scaled copy), and the same whatever the particle order.

use slod::metrics::{
    density_error, force_error, lagrangian_error, lagrangian_radii, momentum_drift, position_error,
    Snapshot,
};
use slod::roi::Aabb;

struct State {
    pos: [Vec<f32>; 3],
    mass: Vec<f32>,
    id: Vec<slod::store::ParticleId>,
}

impl State {
    fn snap(&self) -> Snapshot<'_> {
        Snapshot {
            pos: [&self.pos[0], &self.pos[1], &self.pos[2]],
            mass: &self.mass,
            id: &self.id,
        }
    }

    fn map(&self, f: impl Fn([f32; 3]) -> [f32; 3]) -> State {
        let mut out = State {
            pos: [Vec::new(), Vec::new(), Vec::new()],
            mass: self.mass.clone(),
            id: self.id.clone(),
        };
        for i in 0..self.mass.len() {
            let p = f([self.pos[0][i], self.pos[1][i], self.pos[2][i]]);
            for (o, v) in out.pos.iter_mut().zip(p) {
                o.push(v);
            }
        }
        out
    }

    /// The same particles in reverse order.
    fn reversed(&self) -> State {
        let rev = |v: &Vec<f32>| v.iter().rev().copied().collect::<Vec<_>>();
        State {
            pos: [rev(&self.pos[0]), rev(&self.pos[1]), rev(&self.pos[2])],
            mass: rev(&self.mass),
            id: self.id.iter().rev().copied().collect(),
        }
    }
}

/// A 20 × 10 lattice in [0, 2) × [0, 1), unit masses.
fn lattice() -> State {
    let mut s = State {
        pos: [Vec::new(), Vec::new(), Vec::new()],
        mass: Vec::new(),
        id: Vec::new(),
    };
    for i in 0..200u64 {
        s.pos[0].push((i % 20) as f32 * 0.1 + 0.05);
        s.pos[1].push((i / 20) as f32 * 0.1 + 0.05);
        s.pos[2].push(0.0);
        s.mass.push(1.0);
        s.id.push(slod::store::ParticleId::from_raw(i));
    }
    s
}

fn view() -> Aabb {
    Aabb::new(
        glam::Vec3::new(0.0, 0.0, -1.0),
        glam::Vec3::new(4.0, 4.0, 1.0),
    )
}

#[test]
fn position_error_is_zero_for_identical_states_and_the_shift_over_the_diagonal() {
    let a = lattice();
    assert_eq!(position_error(a.snap(), a.snap()), Some(0.0));
    let b = a.map(|p| [p[0] + 0.3, p[1], p[2]]);
    // Bounding box of the reference: 1.9 × 0.9 × 0 → diagonal sqrt(1.9² + 0.9²).
    let want = 0.3 / (1.9f64.powi(2) + 0.9f64.powi(2)).sqrt();
    let got = position_error(a.snap(), b.snap()).unwrap();
    assert!((got - want).abs() < 1e-6 * want, "{got} {want}");
    let got_rev = position_error(a.snap(), b.reversed().snap()).unwrap();
    assert!((got_rev - got).abs() < 1e-12);
}

#[test]
fn density_error_is_zero_for_identical_states_one_for_disjoint_ones_and_order_free() {
    let a = lattice();
    assert_eq!(density_error(a.snap(), a.snap(), &view()), 0.0);
    assert!(density_error(a.snap(), a.reversed().snap(), &view()).abs() < 1e-12);
    // Moved 2.5 up: no cell of the smoothed maps overlaps.
    let far = a.map(|p| [p[0], p[1] + 2.5, p[2]]);
    let d = density_error(a.snap(), far.snap(), &view());
    assert!((d - 1.0).abs() < 1e-12, "{d}");
    // Half the mass moved away: half the map differs.
    let mut half = a.map(|p| p);
    for i in 0..100 {
        half.pos[1][i] += 2.5;
    }
    let h = density_error(a.snap(), half.snap(), &view());
    assert!((h - 0.5).abs() < 1e-9, "{h}");
}

#[test]
fn lagrangian_radii_error_is_zero_for_identical_states_and_one_for_a_doubled_copy() {
    let a = lattice();
    let to64 = |s: &State| -> ([Vec<f64>; 3], Vec<f64>) {
        (
            std::array::from_fn(|k| s.pos[k].iter().map(|&x| f64::from(x)).collect()),
            s.mass.iter().map(|&m| f64::from(m)).collect(),
        )
    };
    let (p, m) = to64(&a);
    let r = lagrangian_radii([&p[0], &p[1], &p[2]], &m);
    assert!(r[0] > 0.0 && r[0] < r[1] && r[1] < r[2]);
    assert_eq!(lagrangian_error(r, r), 0.0);
    let (p2, m2) = to64(&a.map(|q| [2.0 * q[0] + 5.0, 2.0 * q[1], 0.0]));
    let r2 = lagrangian_radii([&p2[0], &p2[1], &p2[2]], &m2);
    assert!((lagrangian_error(r, r2) - 1.0).abs() < 1e-6);
    let (pr, mr) = to64(&a.reversed());
    assert_eq!(lagrangian_radii([&pr[0], &pr[1], &pr[2]], &mr), r);
}

#[test]
fn force_and_momentum_errors_have_their_known_values() {
    let exact = [vec![1.0, 0.0], vec![0.0, 2.0], vec![0.0, 0.0]];
    assert_eq!(force_error(&exact, &exact).rms, 0.0);
    // 10 % too strong on both bodies.
    let off = [vec![1.1, 0.0], vec![0.0, 2.2], vec![0.0, 0.0]];
    let e = force_error(&off, &exact);
    assert!((e.rms - 0.1).abs() < 1e-12 && (e.max - 0.1).abs() < 1e-12);
    // Swapping the body order in both changes nothing.
    let swap = |v: &[Vec<f64>; 3]| v.clone().map(|a| vec![a[1], a[0]]);
    assert_eq!(force_error(&swap(&off), &swap(&exact)), e);
    assert_eq!(momentum_drift([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], 5.0), 0.0);
    assert!((momentum_drift([0.0; 3], [3.0, 4.0, 0.0], 10.0) - 0.5).abs() < 1e-15);
}
