//! The event queue: births, deaths, merges and splits as they happen, accounting for every
//! particle alive.

mod common;

use slod::motion::MotionModel;
use slod::prelude::*;
use slod::system::Event;
use std::collections::BTreeSet;

#[test]
fn events_account_for_every_particle_alive() {
    // A tight linear-model tolerance, so that the error control's splits happen in this short
    // run (at the default, 0.2 breadths, the paper-scale fountain needs none in 400 steps).
    let mut scene = common::fountain_with(16, 3, MotionModel::Linear);
    for roi in &mut scene.rois {
        roi.params.tolerance = 0.01 * roi.params.max_breadth;
    }
    let mut sim = common::fixed(&scene);
    assert!(sim.drain_events().is_empty(), "off by default");
    sim.record_events(true);
    let mut alive = BTreeSet::new();
    let (mut merges, mut splits, mut births) = (0, 0, 0);
    for step in 0..400 {
        sim.advance().unwrap();
        for e in sim.drain_events() {
            match e {
                Event::Born { first, count } => {
                    births += count;
                    assert!(alive.insert(first) || count == 0);
                    alive.extend((first.raw()..first.raw() + count).map(ParticleId::from_raw));
                }
                Event::Died { id } => assert!(alive.remove(&id), "{id} died twice or unborn"),
                Event::Merged(m) => {
                    merges += 1;
                    assert!(m.mass_a > 0.0 && m.mass_b > 0.0);
                }
                Event::Split { count } => splits += count,
            }
        }
        if step == 200 {
            // A kill is an event too (drained with the next step's).
            let victim = *alive.iter().next().expect("particles by now");
            sim.kill(victim).unwrap();
        }
    }
    assert_eq!(births, sim.next_id().raw());
    let live: BTreeSet<ParticleId> = common::positions_by_id(&sim).iter().map(|e| e.0).collect();
    assert_eq!(live, alive, "born minus died is what is alive");
    assert!(merges > 0 && splits > 0, "merges {merges}, splits {splits}");
    sim.record_events(false);
    sim.advance().unwrap();
    assert!(sim.drain_events().is_empty());
}
