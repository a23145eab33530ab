//! The default phantom becomes a case folder, the case a scene bundle, the bundle a
//! calibration run on worker processes, through the binaries as a user runs them: the
//! insertion and the placement simulation must succeed on the anatomy as shipped, the
//! scene must reach the workers, and a result must not depend on the process that computed
//! it. No unit test exercises this whole.

use brachyfit_tests::{Daemon, Scratch, binary, run};
use serde_json::Value;

fn last_json(out: &std::process::Output) -> Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "failed:\n{stdout}\n{stderr}");
    serde_json::from_str(stdout.lines().last().expect("a JSON line")).expect("the last line is JSON")
}

/// The points of a VTU file as written by `brachyfit`: as many as it declares, all finite.
fn vtu_points(path: &std::path::Path) -> usize {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(text.starts_with("<?xml") && text.trim_end().ends_with("</VTKFile>"), "{}", path.display());
    let declared: usize = text.split("NumberOfPoints=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
    let points = text.split("<Points>").nth(1).unwrap().split("</Points>").next().unwrap();
    let rows: Vec<&str> = points.lines().filter(|l| !l.starts_with('<') && !l.is_empty()).collect();
    assert_eq!(rows.len(), declared, "{}", path.display());
    for r in rows {
        let c: Vec<f64> = r.split(' ').map(|v| v.parse().unwrap()).collect();
        assert!(c.len() == 3 && c.iter().all(|v| v.is_finite()), "{r}");
    }
    declared
}

/// A PNG that decodes at the size it was drawn, and its SVG twin, whole.
fn picture(stem: &std::path::Path, size: (u32, u32)) {
    let png = stem.with_extension("png");
    let decoder = png::Decoder::new(std::fs::File::open(&png).unwrap());
    let mut reader = decoder.read_info().unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    assert_eq!((info.width, info.height), size, "{}", png.display());
    assert!(buf.iter().any(|&b| b != 255), "{} is blank", png.display());
    let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
    assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"), "{}", stem.display());
}

/// `brachyfit report` on the run's store, with one stored evaluation's deformation field
/// (refused without `--allow-failed`, as the evaluation did not succeed): every file it
/// promises exists and parses, and the solutions it simulated again came back to their
/// stored bits.
fn check_report(scratch: &Scratch, db: &std::path::Path, rows: &[&str], report: &Value) {
    let out = scratch.path("report");
    let c: Vec<&str> = rows[0].split(',').collect();
    let chosen = format!("1-{}-{}", c[1], c[2]);
    // The run's evaluations stop at a small iteration budget, short of equilibrium.
    let stored: f64 = c[6].parse().unwrap();
    assert!(stored > 0.0, "{}", rows[0]);
    let args = ["report", "--db", db.to_str().unwrap(), "--out", out.to_str().unwrap()];
    let bad = run("brachyfit", &[&args[..], &["--solution", "1-99-0"]].concat());
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("no evaluation 1-99-0"));
    assert!(!out.exists());
    // A simulation that did not succeed is no ground truth: refused before the report's
    // simulations, with nothing written, unless asked for.
    let bad = run("brachyfit", &[&args[..], &["--solution", &chosen]].concat());
    let said = String::from_utf8_lossy(&bad.stderr);
    let refused = format!("--solution {chosen}: its simulation did not succeed");
    assert!(!bad.status.success() && said.contains(&refused), "{said}");
    assert!(!out.exists());
    let made = last_json(&run("brachyfit", &[&args[..], &["--solution", &chosen, "--allow-failed"]].concat()));
    eprintln!("{made}");
    let again = run("brachyfit", &args);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("already exists"));

    let case = out.join("case");
    picture(&case.join("front"), (900, 900));
    picture(&case.join("views"), (1500, 620));
    picture(&case.join("progress"), (900, 700));
    let progress = std::fs::read_to_string(case.join("progress.csv")).unwrap();
    let rows: Vec<Vec<f64>> =
        progress.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert!(!rows.is_empty() && rows.windows(2).all(|w| w[1][0] != w[0][0] || w[1][2] >= w[0][2]), "{progress}");
    let page = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(page.contains("Hypervolume (the area"), "{page}");
    assert!(page.contains("same bits") && !page.contains("different bits"), "{page}");
    assert!(page.contains("Outcomes: ") && page.contains(" while "), "how the evaluations ended: {page}");
    assert!(page.contains("The fronts are of the settings better than the start on both organs"), "{page}");
    let table = std::fs::read_to_string(case.join("solutions.csv")).unwrap();
    let mut lines = table.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[4], "force_x (N)");
    let listed: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(!listed.is_empty());
    for row in &listed {
        assert_eq!(row.len(), header.len(), "{row:?}");
        assert_eq!(row.last(), Some(&"true"), "simulated again to the same bits: {row:?}");
        for organ in ["vagina-uterus", "bladder"] {
            let mesh = case.join("meshes").join(format!("{}-{organ}.vtu", row[0]));
            let nodes = report[organ.replace('-', "_")]["nodes"].as_u64().unwrap();
            assert_eq!(vtu_points(&mesh) as u64, nodes, "{}", mesh.display());
        }
    }

    // The deformation field: a float32 vector per planning voxel, NIfTI's vector intent,
    // finite everywhere; the diagnostic labels warped by it land on the simulated organs.
    let field = out.join(format!("solution-{chosen}"));
    let object = nifti::ReaderOptions::new().read_file(field.join("displacement.nii.gz")).unwrap();
    use nifti::NiftiObject;
    let h = object.header();
    let planning =
        brachyfit_case::nifti::read_labels(&field.join("targets.nii.gz"), brachyfit_case::grid::Convention::Ras)
            .unwrap();
    let [nx, ny, nz] = planning.grid.dims;
    assert_eq!(h.dim[..6], [5, nx as u16, ny as u16, nz as u16, 1, 3]);
    assert_eq!((h.intent_code, h.datatype), (1007, 16));
    let data = nifti::IntoNdArray::into_ndarray::<f32>(object.into_volume()).unwrap();
    assert!(data.iter().all(|v| v.is_finite()) && data.iter().any(|v| *v != 0.0));
    let warped = brachyfit_case::nifti::read_labels(
        &field.join("warped-diagnostic.nii.gz"),
        brachyfit_case::grid::Convention::Ras,
    )
    .unwrap();
    assert_eq!(warped.grid.dims, planning.grid.dims);
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(field.join("deformation.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "not-converged", "{summary}");
    assert_eq!(summary["violation"].as_f64().map(f64::to_bits), Some(stored.to_bits()), "{summary}");
    assert_eq!(summary["reproduced"], true, "{summary}");
    for d in summary["warped_dice"].as_array().unwrap() {
        assert!(d.as_f64().unwrap() > 0.8, "the warped labels and the simulated organs: {summary}");
    }
    // Both organs have lumens, filled from their walls; the field folds in few voxels.
    for n in summary["lumen_voxels"].as_array().unwrap() {
        assert!(n.as_u64().unwrap() > 0, "{summary}");
    }
    assert!(summary["folded_voxels"].as_u64().unwrap() < (nx * ny * nz / 100) as u64, "{summary}");
    for organ in ["vagina-uterus", "bladder"] {
        vtu_points(&field.join(format!("{organ}-simulated.vtu")));
    }
}

/// An exported evaluation row's parameters as `simulate --params` takes them.
fn settings(c: &[&str]) -> String {
    let names = brachyfit_common::placement::NAMES.iter();
    names.enumerate().map(|(k, n)| format!("{n}={}", c[11 + k])).collect::<Vec<_>>().join(",")
}

/// An evaluation simulated again on other CPUs, under QEMU's user-mode emulation
/// (`qemu-x86_64 -cpu MODEL`; scripts/test installs it): a Haswell (AVX2 and FMA, no
/// AVX-512) writes the same meshes, to the last bit, as this machine did into `native`; a
/// Nehalem (no FMA) is refused with nothing written (`brachyfit_fem::arithmetic`). Meshes,
/// not objectives: after a few iterations the Dice values can hide a difference in the last
/// bits of the positions. The arithmetic fingerprint a worker registers with follows: the
/// Haswell's is this machine's and the Nehalem's is not, so a coordinator here would take
/// the first as a worker and refuse the second.
#[cfg(target_arch = "x86_64")]
fn other_cpus(scratch: &Scratch, scene: &str, row: &str, iterations: &str, native: &std::path::Path) {
    let c: Vec<&str> = row.split(',').collect();
    let under = |cpu: &str, out: &std::path::Path| {
        std::process::Command::new("qemu-x86_64")
            .args(["-cpu", cpu])
            .arg(binary("brachyfit"))
            .args(["simulate", "--scene", scene, "--iterations", iterations, "--params", &settings(&c)])
            .arg("--out")
            .arg(out)
            .output()
            .expect("qemu-x86_64 runs (Debian's qemu-user; scripts/test installs it)")
    };
    let haswell = scratch.path("haswell");
    last_json(&under("Haswell", &haswell));
    for mesh in ["vagina-uterus-simulated.vtu", "bladder-simulated.vtu"] {
        let (a, b) = (std::fs::read(native.join(mesh)).unwrap(), std::fs::read(haswell.join(mesh)).unwrap());
        assert!(a == b, "{mesh}: an AVX2 CPU gives other bits than this one");
    }
    let fingerprint = |cpu: Option<&str>| {
        let mut command = match cpu {
            Some(cpu) => {
                let mut c = std::process::Command::new("qemu-x86_64");
                c.args(["-cpu", cpu]).arg(binary("brachyfit-worker"));
                c
            }
            None => std::process::Command::new(binary("brachyfit-worker")),
        };
        let out = command.arg("--version").output().expect("brachyfit-worker --version runs");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8(out.stdout).unwrap();
        text.lines().find_map(|l| l.strip_prefix("arithmetic ")).expect("an arithmetic line").to_string()
    };
    let here = fingerprint(None);
    assert_eq!(here, brachyfit_fem::arithmetic::fingerprint(), "the worker's fingerprint is this process's");
    assert_eq!(fingerprint(Some("Haswell")), here, "an AVX2 CPU registers as one that rounds like this one");
    assert_ne!(fingerprint(Some("Nehalem")), here, "a CPU without FMA registers as one that rounds otherwise");
    let nehalem = scratch.path("nehalem");
    let refused = under("Nehalem", &nehalem);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("this CPU lacks AVX2 and FMA"), "{err}");
    assert!(!nehalem.exists(), "nothing written on a refused CPU");
}

#[test]
fn the_default_phantom_prepares_into_a_scene_that_workers_calibrate() {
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

    // An --out that cannot be the scene is refused before the meshing, and before an
    // export is written without it; a scene that cannot be written once the meshing is done
    // (its folder would be inside a file) takes its export with it.
    let export = scratch.path("export");
    let unwritable = case.join("case.toml").join("scene.bundle");
    for (out, expect) in [
        (scratch.0.clone(), "is a folder"),
        (export.clone(), "both --out and --export"),
        (unwritable, "case.toml/scene.bundle"),
    ] {
        let (case, out, export) = (case.to_str().unwrap(), out.to_str().unwrap(), export.to_str().unwrap());
        let refused = run("brachyfit", &["prepare", "--case", case, "--out", out, "--export", export]);
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert!(!refused.status.success() && stderr.contains(expect), "{stderr}");
        assert!(!std::path::Path::new(export).exists(), "{expect}: nothing exported");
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
    let scene = scene.to_str().unwrap();

    // One evaluation by hand at the defaults (no force, no padding, the bladder as it is):
    // the start state, scored as `prepare` scored it.
    let sim = scratch.path("sim");
    let one = last_json(&run("brachyfit", &["simulate", "--scene", scene, "--out", sim.to_str().unwrap()]));
    eprintln!("{one}");
    assert_eq!(one["status"], "converged", "{one}");
    assert_eq!(one["violation"], 0.0);
    for (organ, start) in [("vagina_uterus", &report["start_dice"][0]), ("bladder", &report["start_dice"][1])] {
        let d = one["dice"][organ].as_f64().unwrap();
        assert!((d - start.as_f64().unwrap()).abs() < 0.01, "{organ}: Dice {d}, start {start}");
        let rms = one["rms_mm"][organ].as_f64().unwrap();
        assert!((0.1..20.0).contains(&rms), "{organ}: RMS {rms} mm");
    }
    assert_eq!(vtu_points(&sim.join("vagina-uterus-simulated.vtu")) as u64, report["vagina_uterus"]["nodes"]);
    assert_eq!(vtu_points(&sim.join("bladder-simulated.vtu")) as u64, report["bladder"]["nodes"]);
    let masks =
        brachyfit_case::nifti::read_labels(&sim.join("simulated-masks.nii.gz"), brachyfit_case::grid::Convention::Ras)
            .unwrap();
    for label in [1, 2] {
        assert!(masks.labels.contains(&label), "label {label} missing from the masks");
    }
    let bad = run("brachyfit", &["simulate", "--scene", scene, "--out", "x", "--params", "padding_1=50"]);
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("`padding_1`"));
    assert!(!std::path::Path::new("x").exists(), "nothing written for a refused setting");

    // A short calibration on two worker processes, which fetch the scene from the
    // coordinator; a small iteration budget keeps each evaluation short (most of the box
    // then ends not converged, graded, which is what this run must store too).
    let db = scratch.path("run.db");
    let budget = "6";
    let iterations = "12";
    let args = ["run", "--scene", scene, "--budget", budget, "--iterations", iterations, "--workers", "2"];
    let out = run("brachyfit", &[&args[..], &["--db", db.to_str().unwrap()]].concat());
    let done = last_json(&out);
    assert_eq!(done["evaluations"], 6, "{done}");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("6/6 evaluations, hypervolume "), "the last progress line measures the front: {log}");
    let csv = scratch.path("evaluations.csv");
    let export = ["export", "--db", db.to_str().unwrap(), "--run", "1", "--what", "evaluations"];
    let out = run("brachyfit", &[&export[..], &["--out", csv.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[11..21], brachyfit_common::placement::NAMES, "the parameters by name");
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 6);
    // The same parameters in another process, on two threads: the same bits.
    for row in &rows[..2] {
        let c: Vec<&str> = row.split(',').collect();
        assert_eq!(c[3], "ok", "{row}");
        assert!(row.contains("\"\"dice\"\":["), "the worker's details are stored: {row}");
        let again = scratch.path(&format!("again-{}", c[2]));
        let one = last_json(&run(
            "brachyfit",
            &[
                "simulate",
                "--scene",
                scene,
                "--out",
                again.to_str().unwrap(),
                "--iterations",
                iterations,
                "--threads",
                "2",
                "--params",
                &settings(&c),
            ],
        ));
        let f: Vec<f64> = [c[4], c[5]].iter().map(|v| v.parse().unwrap()).collect();
        let g: Vec<f64> = one["objectives"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(
            f.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            g.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(c[6].parse::<f64>().unwrap().to_bits(), one["violation"].as_f64().unwrap().to_bits(), "{row}");
    }
    #[cfg(target_arch = "x86_64")]
    {
        let idx = rows[0].split(',').nth(2).unwrap();
        other_cpus(&scratch, scene, rows[0], iterations, &scratch.path(&format!("again-{idx}")));
    }

    check_report(&scratch, &db, &rows, report);

    // A study submitted to a daemon brings its scene bundle along (checked whole there); a
    // second study of the same scene finds it stored.
    let daemon = Daemon::start(&scratch.0, 30_000);
    for seed in ["1", "2"] {
        let out = daemon.cli(&["study", "submit", "--scene", scene, "--budget", "2", "--seeds", seed]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let status = String::from_utf8(daemon.cli(&["status"]).stdout).unwrap();
    assert_eq!(status.lines().count(), 4, "a header, two runs, the workers: {status}");
    // A well-formed scene whose targets cannot be scored (its bladder's label is on no
    // voxel) is refused by the daemon, which prepares them as a worker would; without
    // --allow-worse-than-start the client itself would have refused it, scoring the start.
    let (mut unscorable, _) = brachyfit_case::bundle::Bundle::read(std::path::Path::new(scene), None).unwrap();
    unscorable.targets.bladder = 99;
    let unscorable_path = scratch.path("unscorable.scene");
    unscorable.write(&unscorable_path).unwrap();
    let out = daemon.cli(&[
        "study",
        "submit",
        "--scene",
        unscorable_path.to_str().unwrap(),
        "--allow-worse-than-start",
        "--budget",
        "2",
        "--seeds",
        "1",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("the planning map has no label 99"), "{stderr}");
    assert_eq!(String::from_utf8(daemon.cli(&["status"]).stdout).unwrap(), status, "nothing submitted");
    let measured = status.lines().skip(1).take(2).all(|l| l.split_whitespace().nth(6) == Some("0.0000"));
    assert!(measured, "a placement's front is measured in Dice space, at 0 before any result: {status}");
    // The study's experiment in one command: a study per case, the runs seeded 1 to N. A
    // scene that cannot be read stops it before anything is submitted.
    let missing = scratch.path("missing.scene");
    let out =
        daemon.cli(&["study", "experiment", "--scene", scene, "--scene", missing.to_str().unwrap(), "--runs", "3"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("missing.scene"));
    assert_eq!(String::from_utf8(daemon.cli(&["status"]).stdout).unwrap().lines().count(), 4, "nothing submitted");
    let out = daemon.cli(&["study", "experiment", "--scene", scene, "--runs", "3", "--budget", "2"]);
    let submitted = last_json(&out);
    assert_eq!(submitted["runs"].as_array().unwrap().len(), 3, "{submitted}");
    let status = String::from_utf8(daemon.cli(&["status"]).stdout).unwrap();
    assert_eq!(status.lines().count(), 7, "a header, five runs, the workers: {status}");
}
