//! The viewer: an off-screen frame of the fountain shows particles (lit pixels, many colours),
//! and `slod view --screenshot` writes such a PNG, in a window under Xvfb when `xvfb-run` is
//! there (CI installs it and sets `SLOD_REQUIRE_XVFB=1`), else off-screen.

use slod::compare::scenes::fountain_framing;
use slod::prelude::*;
use slod::viewer::Viewer;
use std::collections::BTreeSet;
use std::process::Command;

/// Lit pixels and distinct colours of an RGB image.
fn stats(rgb: impl Iterator<Item = [u8; 3]>) -> (usize, usize) {
    let mut lit = 0;
    let mut colours = BTreeSet::new();
    for p in rgb {
        if p.iter().map(|&c| u32::from(c)).sum::<u32>() > 200 {
            lit += 1;
        }
        colours.insert(p);
    }
    (lit, colours.len())
}

/// `slod view storm` (issue 19): the storm's scene and picture box, as the command builds them,
/// show snow after a second of emission.
#[test]
fn the_storm_is_a_viewer_scene() {
    let (scene, view, budget) = slod::viewer::scene(Some("storm"), None).unwrap();
    assert!(budget.is_none());
    let mut v = Viewer::new(&scene, view, None, 320, 240).unwrap();
    let lit = |v: &Viewer| {
        stats(
            v.pixels()
                .iter()
                .map(|&p| [(p >> 16) as u8, (p >> 8) as u8, p as u8]),
        )
        .0
    };
    v.render().unwrap();
    let before = lit(&v);
    for _ in 0..60 {
        v.step(1.0 / 60.0).unwrap();
    }
    v.render().unwrap();
    let after = lit(&v);
    assert!(
        after > before + 50,
        "snow in the storm's picture: {before} then {after} lit pixels"
    );
    assert!(slod::viewer::scene(Some("galaxy"), None).is_err());
}

#[test]
fn an_off_screen_frame_shows_the_particles() {
    let scene = fountain(&FountainConfig::default()).unwrap();
    let mut v = Viewer::new(&scene, fountain_framing().view, None, 320, 240).unwrap();
    v.render().unwrap();
    let (lit_before, _) = stats(
        v.pixels()
            .iter()
            .map(|&p| [(p >> 16) as u8, (p >> 8) as u8, p as u8]),
    );
    for _ in 0..120 {
        v.step(1.0 / 60.0).unwrap();
    }
    v.render().unwrap();
    let (lit, colours) = stats(
        v.pixels()
            .iter()
            .map(|&p| [(p >> 16) as u8, (p >> 8) as u8, p as u8]),
    );
    assert!(
        lit > lit_before + 50,
        "particles appear: {lit_before} then {lit} lit pixels"
    );
    assert!(colours > 20, "clusters tinted: {colours} colours");
    v.show_slod = false;
    v.tint = false;
    v.render().unwrap();
    let (lit_base, _) = stats(
        v.pixels()
            .iter()
            .map(|&p| [(p >> 16) as u8, (p >> 8) as u8, p as u8]),
    );
    assert!(lit_base > 50, "the baseline shows too");
    assert!(Viewer::new(&scene, fountain_framing().view, None, 10, 10).is_err());
}

#[test]
fn the_program_writes_a_screenshot_with_particles() {
    let dir = std::env::temp_dir().join(format!("slod-view-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("view.png");
    let xvfb = Command::new("xvfb-run").arg("--help").output().is_ok();
    if std::env::var_os("SLOD_REQUIRE_XVFB").is_some() {
        assert!(xvfb, "SLOD_REQUIRE_XVFB is set but xvfb-run is missing");
    }
    let slod = env!("CARGO_BIN_EXE_slod");
    let args = ["view", "fountain", "--frames", "90", "--screenshot"];
    let out = if xvfb {
        Command::new("xvfb-run")
            .args(["-a", "-s", "-screen 0 1280x800x24", slod])
            .args(args)
            .arg(&png)
            .output()
    } else {
        Command::new(slod)
            .args(args)
            .arg(&png)
            .env_remove("DISPLAY")
            .output()
    }
    .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    if xvfb {
        assert!(text.contains("shown in a window"), "{text}");
    }
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let (lit, colours) = stats(
        buf[..info.buffer_size()]
            .chunks(3)
            .map(|c| [c[0], c[1], c[2]]),
    );
    assert!(lit > 100, "{lit} lit pixels");
    assert!(colours > 20, "not uniform: {colours} colours");
    std::fs::remove_dir_all(&dir).ok();
}
