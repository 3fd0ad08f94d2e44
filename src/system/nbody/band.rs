//! One mass band's cluster bodies, gathered for the Barnes-Hut solver (§6.1's mass
//! partition: the heavy band and the light band each make a tree): the band's clusters by
//! slot, their centres and masses, and where their accelerations and tidal tensors come back
//! before they are scattered to the clusters' slots.

use crate::cluster::Clusters;
use crate::dynamics::gravity::{Bodies, TidalOut, TIDAL};

/// Gathered cluster bodies of one mass band.
#[derive(Debug, Clone, Default)]
pub(super) struct Band {
    pub(super) slots: Vec<u32>,
    pub(super) pos: [Vec<f64>; 3],
    pub(super) mass: Vec<f64>,
    acc: [Vec<f64>; 3],
    tidal: [Vec<f64>; TIDAL],
    /// Squared radius of each cluster's members' box (the tidal smoothing; linear model).
    radius2: Vec<f64>,
    /// Whether each cluster wants its tidal tensor (two members or more; linear model).
    wanted: Vec<bool>,
    concentration: Vec<f64>,
}

impl Band {
    /// The band's clusters (those `keep` takes), and with `radius2` (by slot) their tidal
    /// smoothing.
    pub(super) fn gather(
        &mut self,
        cl: &Clusters,
        radius2: Option<&[f64]>,
        keep: impl Fn(u32) -> bool,
    ) {
        self.slots.clear();
        self.slots
            .extend((0..cl.slots() as u32).filter(|&c| cl.alive[c as usize] && keep(c)));
        for a in 0..3 {
            self.pos[a].clear();
            self.pos[a].extend(self.slots.iter().map(|&c| cl.centre[a][c as usize]));
        }
        self.mass.clear();
        self.mass
            .extend(self.slots.iter().map(|&c| cl.mass[c as usize]));
        self.radius2.clear();
        self.wanted.clear();
        if let Some(r2) = radius2 {
            self.radius2
                .extend(self.slots.iter().map(|&c| r2[c as usize]));
            self.wanted
                .extend(self.slots.iter().map(|&c| cl.count[c as usize] > 1));
        }
    }

    /// The solver's view of the band: its bodies and where accelerations go, and where tidal
    /// tensors go when they are wanted.
    pub(super) fn split(
        &mut self,
        linear: bool,
    ) -> ((Bodies<'_>, &mut [Vec<f64>; 3]), Option<TidalOut<'_>>) {
        let Band {
            pos,
            mass,
            acc,
            tidal,
            radius2,
            wanted,
            concentration,
            ..
        } = self;
        let bodies = Bodies::new([&pos[0], &pos[1], &pos[2]], mass);
        let t = linear.then_some(TidalOut {
            out: tidal,
            concentration,
            smoothing2: radius2,
            wanted: Some(wanted),
        });
        ((bodies, acc), t)
    }

    pub(super) fn scatter(
        &self,
        acc: &mut [Vec<f64>; 3],
        tidal: Option<(&mut [Vec<f64>; TIDAL], &mut Vec<f64>)>,
    ) {
        let put = |dst: &mut Vec<f64>, src: &[f64]| {
            for (k, &c) in self.slots.iter().enumerate() {
                dst[c as usize] = src[k];
            }
        };
        for (dst, src) in acc.iter_mut().zip(&self.acc) {
            put(dst, src);
        }
        if let Some((tidal, conc)) = tidal {
            for (dst, src) in tidal.iter_mut().zip(&self.tidal) {
                put(dst, src);
            }
            put(conc, &self.concentration);
        }
    }
}
