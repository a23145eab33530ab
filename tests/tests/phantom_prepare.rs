//! The default phantom becomes a case folder, and the case a scene bundle, through the
//! binaries as a user runs them: the insertion and the placement simulation must succeed
//! on the anatomy as shipped, which no unit test exercises whole.

use brachyfit_tests::{Scratch, run};
use serde_json::Value;

fn last_json(out: &std::process::Output) -> Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "failed:\n{stdout}\n{stderr}");
    serde_json::from_str(stdout.lines().last().expect("a JSON line")).expect("the last line is JSON")
}

#[test]
fn the_default_phantom_prepares_into_a_scene() {
    let scratch = Scratch::new("phantom-prepare");
    let case = scratch.path("case");
    let made = last_json(&run("brachyfit", &["phantom", "--out", case.to_str().unwrap()]));
    eprintln!("{made}");
    for file in ["case.toml", "diagnostic.nii.gz", "planning.nii.gz", "applicator.stl"] {
        assert!(case.join(file).is_file(), "{file} missing");
    }
    let phantom = &made["phantom"];
    assert!(phantom["truth_status"].as_str().unwrap().starts_with("converged"), "{phantom}");
    for v in phantom["planning_volumes"].as_array().unwrap() {
        assert!((20.0..300.0).contains(&v.as_f64().unwrap()), "planning volume {v} cm^3");
    }

    let scene = scratch.path("scene.bundle");
    let prepared =
        last_json(&run("brachyfit", &["prepare", "--case", case.to_str().unwrap(), "--out", scene.to_str().unwrap()]));
    eprintln!("{prepared}");
    let report = &prepared["report"];
    // The target comes from another model: the start state overlaps it, but not wholly.
    for d in report["start_dice"].as_array().unwrap() {
        assert!((0.3..0.97).contains(&d.as_f64().unwrap()), "start Dice {d}");
    }
    assert!(report["applicator_clearance"].as_f64().unwrap() > 0.0, "{report}");
    for (organ, nodes) in [("vagina_uterus", 1_000..2_000), ("bladder", 300..700)] {
        let q = &report[organ];
        assert!(q["problem"].is_null(), "{organ}: {q}");
        assert!(nodes.contains(&q["nodes"].as_u64().unwrap()), "{organ}: {q}");
    }
    // The bundle on disk is whole: it reads back under the digest printed.
    let digest = prepared["digest"].as_str().unwrap();
    brachyfit_case::bundle::Bundle::read(&scene, Some(digest)).expect("the bundle reads back");
}
