//! View ROIs that follow a camera: moving them every frame keeps the bookkeeping (no particle
//! lost or duplicated, blocks disjoint), and the centre of the view ends up finer than the
//! background.

mod common;

use slod::motion::MotionModel;
use slod::prelude::*;
use slod::view::CameraPath;

#[test]
fn view_rois_follow_an_orbiting_camera_without_losing_a_particle() {
    let mut scene = common::fountain_with(32, 1, MotionModel::Rigid);
    let bg = scene.rois.last().unwrap().params;
    let grid = scene.rois.last().unwrap().region.grid_box();
    let fine = RoiParams {
        max_cluster: 2,
        ..bg
    };
    let path = CameraPath::fountain_orbit();
    let first = scene.rois.len() - 1;
    let [c, o] = path.at(0.0).rois(grid, fine, bg).unwrap();
    scene.rois.insert(first, o);
    scene.rois.insert(first, c);
    let mut sim = common::fixed(&scene);
    for step in 0..240 {
        sim.set_camera(first, &path.at(sim.time())).unwrap();
        sim.advance().unwrap();
        if step % 40 == 0 {
            sim.check_invariants().unwrap();
        }
    }
    sim.check_invariants().unwrap();
    // The view ROIs must be two ROIs ahead of the background.
    assert!(sim.set_camera(first + 1, &path.at(0.0)).is_err());
    // Clusters in the centre of the view hold at most the fine size.
    let cl = sim.cluster_set();
    let in_centre: Vec<usize> = cl
        .live_slots()
        .filter(|&c| cl.roi_of(c) == first)
        .map(|c| cl.size(c))
        .collect();
    assert!(!in_centre.is_empty(), "the camera sees the fountain");
    assert!(in_centre.iter().all(|&n| n <= 2), "{in_centre:?}");
    assert!(sim.particles() > 1_000);
}
