//! Saves and loads one large SLOD fountain with two serde serializers, side by side: postcard 1
//! (the snapshots' payload) and bitcode 0.6, two of the maintained ones that bincode's advisory
//! (RUSTSEC-2025-0141) lists. Prints each one's size, encode and decode throughput (MB of
//! output a second, the best of three alternated rounds) and checks that each round trip is
//! exact. (bincode 1.3, which snapshots used before, was measured beside them once and then
//! dropped from the build, dev-dependencies included: docs/results.md keeps its figures.)
//!
//! `cargo run --release --example snapshot_formats [seconds]` (default 15: the large fountain's
//! ~905,000 particles).

use slod::prelude::*;
use std::time::Instant;

fn main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    let seconds: f64 = std::env::args().nth(1).map_or(Ok(15.0), |s| s.parse())?;
    let scene = fountain(&FountainConfig {
        scale: Scale::Large,
        ..FountainConfig::default()
    })?;
    let mut sim = SlodSim::new(&scene)?;
    sim.set_auto(false);
    while sim.time() < seconds {
        sim.advance()?;
    }
    println!(
        "large fountain at t = {:.1} s: {} particles in {} clusters",
        sim.time(),
        sim.particles(),
        sim.clusters()
    );
    type Codec = (&'static str, fn(&SlodSim) -> Vec<u8>, fn(&[u8]) -> SlodSim);
    let codecs: [Codec; 2] = [
        (
            "postcard 1",
            |s| postcard::to_allocvec(s).expect("encodes"),
            |b| postcard::from_bytes(b).expect("decodes"),
        ),
        (
            "bitcode 0.6",
            |s| bitcode::serialize(s).expect("encodes"),
            |b| bitcode::deserialize(b).expect("decodes"),
        ),
    ];
    let mut best = [(f64::INFINITY, f64::INFINITY); 2];
    let mut sizes = [0usize; 2];
    let mut reference = [Vec::new(), Vec::new(), Vec::new()];
    sim.positions_axes(&mut reference);
    for _round in 0..3 {
        for (k, (_, encode, decode)) in codecs.iter().enumerate() {
            let t = Instant::now();
            let bytes = encode(&sim);
            let enc = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let back = decode(&bytes);
            let dec = t.elapsed().as_secs_f64();
            let mut pos = [Vec::new(), Vec::new(), Vec::new()];
            back.positions_axes(&mut pos);
            assert!(
                pos == reference,
                "{} round trip changed positions",
                codecs[k].0
            );
            sizes[k] = bytes.len();
            best[k] = (best[k].0.min(enc), best[k].1.min(dec));
        }
    }
    println!("| serializer | size MB | encode MB/s | decode MB/s |\n|---|---|---|---|");
    for (k, (name, _, _)) in codecs.iter().enumerate() {
        let mb = sizes[k] as f64 / 1e6;
        println!(
            "| {name} | {mb:.1} | {:.0} | {:.0} |",
            mb / best[k].0,
            mb / best[k].1
        );
    }
    Ok(())
}
