//! The `brachyfit` command line.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};

use brachyfit_common::benchmark::Kind;
use brachyfit_common::problem::{self, ProblemSpec};
use brachyfit_coordinator::daemon::Problem;
use brachyfit_coordinator::{bench, cases, daemon};

#[derive(Parser)]
#[command(
    name = "brachyfit",
    version,
    long_version = brachyfit_coordinator::identity::long_version(),
    about = "Bi-objective calibration of brachytherapy applicator-placement simulations"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Benchmarks that print measured figures.
    #[command(subcommand)]
    Bench(Bench),
    /// Run the coordinator daemon.
    Serve {
        /// Address to listen on, e.g. 0.0.0.0:7070.
        #[arg(long, default_value = "127.0.0.1:7070")]
        listen: SocketAddr,
        /// The SQLite database (created if missing).
        #[arg(long)]
        db: PathBuf,
        /// Bearer token file (created with mode 0600 if missing; default: DB.token).
        #[arg(long)]
        token_file: Option<PathBuf>,
        /// A lease expires after this long without a heartbeat (300 ms to a day).
        #[arg(long, default_value_t = 30_000, value_parser = clap::value_parser!(u64).range(300..=86_400_000))]
        lease_timeout_ms: u64,
        /// Heartbeat interval asked of workers: at least 100 (workers beat no faster) and
        /// shorter than --lease-timeout-ms (default: 5,000, or a third of the lease timeout
        /// where that is shorter).
        #[arg(long, value_parser = clap::value_parser!(u64).range(100..=86_400_000))]
        heartbeat_ms: Option<u64>,
        /// Serve TLS with this certificate (PEM); needs --tls-key.
        #[arg(long, requires = "tls_key")]
        tls_cert: Option<PathBuf>,
        /// The certificate's private key (PEM).
        #[arg(long, requires = "tls_cert")]
        tls_key: Option<PathBuf>,
    },
    /// Optimise a problem in one process: coordinator, local workers, progress; run the
    /// same command again to resume. With no problem named, the built-in phantom
    /// `patient1-utrecht`, written and prepared in the working directory.
    Run {
        #[command(flatten)]
        problem: ProblemArgs,
        /// Evaluations (default: 3,000; for the built-in phantom, 160: two generations,
        /// meant to take ten minutes on two cores; 22 minutes measured, README).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        budget: Option<u64>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "brachyfit.db")]
        db: PathBuf,
        /// Local worker processes.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=256))]
        workers: u64,
        /// Tasks each local worker leases at a time (default: 1 for a placement, whose
        /// evaluations take seconds to minutes, so none waits in a busy worker's queue while
        /// another idles; 4 for the others, where round trips dominate).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=64))]
        worker_batch: Option<u32>,
    },
    /// Studies on a running coordinator.
    #[command(subcommand)]
    Study(Study),
    /// Progress of every run on a running coordinator.
    Status {
        #[command(flatten)]
        remote: Remote,
    },
    /// Whether a coordinator is up and serving (the gRPC health service, which needs no
    /// token): prints `serving` and exits 0, or names what failed and exits 1. For health
    /// checks (the compose file's, a load balancer's).
    Health {
        #[arg(long, env = "BRACHYFIT_COORDINATOR", default_value = "http://127.0.0.1:7070")]
        coordinator: String,
        #[arg(long, env = "BRACHYFIT_CA_FILE")]
        ca_file: Option<PathBuf>,
    },
    /// Write a built-in synthetic patient as a case folder (docs/case.md).
    Phantom {
        /// patient1-venezia, patient1-utrecht, patient2-venezia or consistent.
        #[arg(long, default_value = "patient1-utrecht")]
        case: String,
        /// The case folder to create (must not exist).
        #[arg(long)]
        out: PathBuf,
    },
    /// Turn a case folder into a scene bundle (docs/scene.md): meshes, insertion, targets.
    Prepare {
        #[arg(long)]
        case: PathBuf,
        /// The scene bundle file to write.
        #[arg(long)]
        out: PathBuf,
        /// Also write the start state here: meshes (VTU), masks on the planning grid (NIfTI).
        #[arg(long)]
        export: Option<PathBuf>,
        /// How fine the organ meshes are: the outer walls' vertices relative to the default
        /// (800 vagina-uterus, 250 bladder), 0.25 to 4.
        #[arg(long, default_value_t = 1.0)]
        resolution: f64,
    },
    /// One evaluation of a scene, run here: the deformed meshes (VTU) and masks (NIfTI) in
    /// OUT, one JSON line with both Dice values, both RMS distances, status, violation and
    /// wall time.
    Simulate {
        /// A scene bundle made by `brachyfit prepare`.
        #[arg(long)]
        scene: PathBuf,
        /// Parameter settings `NAME=VALUE`, comma-separated, in the units of docs/protocol.md
        /// (force_x,force_y,force_z N; vagina_uterus_modulus N/mm^2; padding_1..4 mm;
        /// bladder_modulus N/mm^2; bladder_volume cm^3). Not given: no force, no padding,
        /// moduli 0.1 and 0.3 N/mm^2, the bladder at the scene's volume.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        params: Vec<String>,
        /// The output folder (must not exist).
        #[arg(long)]
        out: PathBuf,
        /// Newton iterations for the padding sweep and the equilibrium together.
        #[arg(long, default_value_t = problem::PLACEMENT_ITERATIONS, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        iterations: usize,
        /// Wall-clock limit (s).
        #[arg(long, default_value_t = problem::PLACEMENT_TIMEOUT_SECONDS)]
        timeout: f64,
        /// Threads for the solve (any number gives the same bits).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=brachyfit_fem::parallel::MAX_THREADS))]
        threads: u64,
    },
    /// The report of a store's placement runs: per case, the fronts (PNG, SVG), five
    /// solutions selected along them, orthogonal views of their contours, tables (CSV and
    /// index.html) and their deformed meshes (VTU); with --solution, that solution's
    /// displacement field (NIfTI, ITK convention) and the diagnostic labels warped by it.
    Report {
        #[arg(long)]
        db: PathBuf,
        /// The report's folder (must not exist).
        #[arg(long)]
        out: PathBuf,
        /// A solution's id as the report's tables write it (RUN-GENERATION-INDEX).
        #[arg(long)]
        solution: Option<String>,
        /// Export --solution's deformation even if its simulation did not succeed (a
        /// loading short of equilibrium, a padding not swept in): no ground truth, but the
        /// state it reached, with its status and violation in deformation.json.
        #[arg(long, requires = "solution")]
        allow_failed: bool,
        /// Threads for simulating the selected solutions again (any number gives the same bits).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..=brachyfit_fem::parallel::MAX_THREADS))]
        threads: Option<u64>,
    },
    /// Write a run's evaluations or final front as CSV.
    Export {
        #[arg(long)]
        db: PathBuf,
        #[arg(long)]
        run: i64,
        /// `evaluations` or `front`.
        #[arg(long, value_parser = ["evaluations", "front"])]
        what: String,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Args)]
struct ProblemArgs {
    /// A benchmark problem: zdt1, zdt2, zdt3, zdt4, zdt6, elli1.
    #[arg(long, conflicts_with_all = ["definition", "scene", "case"])]
    problem: Option<Kind>,
    /// The benchmark's number of decision variables (default 10).
    #[arg(long, conflicts_with_all = ["definition", "scene", "case"])]
    dims: Option<usize>,
    /// A problem definition in JSON (see docs/protocol.md): a benchmark or an external command.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["scene", "case"])]
    definition: Option<PathBuf>,
    /// An applicator placement: a scene bundle made by `brachyfit prepare` (docs/scene.md).
    #[arg(long, value_name = "FILE", conflicts_with = "case")]
    scene: Option<PathBuf>,
    /// An applicator placement from a case folder (docs/case.md), prepared first into
    /// CASE.scene beside the folder.
    #[arg(long, value_name = "DIR")]
    case: Option<PathBuf>,
    /// A placement's Newton iterations per evaluation (padding sweep and equilibrium); a
    /// solve still short of equilibrium then counts as not converged.
    #[arg(long, default_value_t = problem::PLACEMENT_ITERATIONS, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    iterations: usize,
    /// A placement's wall-clock limit per evaluation (s); a task past it is handed out again,
    /// and recorded as a failure at its third stop.
    #[arg(long, default_value_t = problem::PLACEMENT_TIMEOUT_SECONDS)]
    timeout: f64,
    /// Let a placement's front hold settings that fit an organ worse than the start (the
    /// applicator inserted, nothing calibrated). By default a result counts as feasible
    /// only where it beats the start on both organs, and one that does not is graded by how
    /// far it falls short (docs/protocol.md).
    #[arg(long)]
    allow_worse_than_start: bool,
}

/// A placement's wall-clock limit, as every command takes it.
fn check_timeout(timeout: f64) -> Result<()> {
    if let Some(e) = brachyfit_common::problem::limit_problem(timeout, false) {
        anyhow::bail!("--timeout: a number of seconds that {e}");
    }
    Ok(())
}

impl ProblemArgs {
    fn given(&self) -> bool {
        self.is_placement() || self.problem.is_some() || self.dims.is_some() || self.definition.is_some()
    }

    fn is_placement(&self) -> bool {
        self.scene.is_some() || self.case.is_some()
    }

    /// Checks what can be checked before any work (a case prepared, the phantom written).
    fn check(&self) -> Result<()> {
        check_timeout(self.timeout)
    }

    /// The problem asked for; ZDT1 in 10 variables when none is named.
    fn problem(&self) -> Result<Problem> {
        self.check()?;
        if let Some(dir) = &self.case {
            return self.placement(&cases::prepare_beside(dir)?);
        }
        if let Some(scene) = &self.scene {
            return self.placement(scene);
        }
        let spec = match &self.definition {
            Some(path) => {
                let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
                let spec =
                    ProblemSpec::from_json(&bytes).with_context(|| format!("problem definition {}", path.display()))?;
                if spec.scene().is_some() {
                    anyhow::bail!(
                        "problem definition {}: a placement is given by its scene bundle (--scene FILE)",
                        path.display()
                    );
                }
                spec
            }
            None => {
                ProblemSpec::Benchmark { problem: self.problem.unwrap_or(Kind::Zdt1), dims: self.dims.unwrap_or(10) }
            }
        };
        spec.space()?;
        Ok(Problem::benchmark(spec))
    }

    fn placement(&self, scene: &std::path::Path) -> Result<Problem> {
        self.check()?;
        cases::placement(scene, self.iterations, self.timeout, !self.allow_worse_than_start)
    }
}

#[derive(Args)]
struct Remote {
    /// The coordinator's address.
    #[arg(long, env = "BRACHYFIT_COORDINATOR", default_value = "http://127.0.0.1:7070")]
    coordinator: String,
    #[arg(long, env = "BRACHYFIT_TOKEN_FILE")]
    token_file: PathBuf,
    /// CA certificate (PEM) to verify a TLS coordinator (`https://` addresses).
    #[arg(long, env = "BRACHYFIT_CA_FILE")]
    ca_file: Option<PathBuf>,
}

impl Remote {
    fn get(&self) -> daemon::Remote<'_> {
        daemon::Remote {
            coordinator: &self.coordinator,
            token_file: &self.token_file,
            ca_file: self.ca_file.as_deref(),
        }
    }
}

#[derive(Subcommand)]
enum Study {
    /// Submit a study: the problem times one run per seed.
    Submit {
        #[command(flatten)]
        remote: Remote,
        #[command(flatten)]
        problem: ProblemArgs,
        #[arg(long, default_value_t = 3_000, value_parser = clap::value_parser!(u64).range(1..))]
        budget: u64,
        /// Seeds, comma-separated.
        #[arg(long, value_delimiter = ',', required = true)]
        seeds: Vec<u64>,
        #[arg(long, default_value = "study")]
        name: String,
    },
    /// The study's experiment in one command: for each case, one study of `--runs` seeded
    /// runs (seeds 1 to N) at the study's budget. Every scene is read, and every case
    /// prepared, before anything is submitted.
    Experiment {
        #[command(flatten)]
        remote: Remote,
        /// Scene bundles made by `brachyfit prepare`; repeat for several cases.
        #[arg(long = "scene", value_name = "FILE")]
        scenes: Vec<PathBuf>,
        /// Case folders, each prepared first into CASE.scene beside it; repeat for several.
        #[arg(long = "case", value_name = "DIR")]
        cases: Vec<PathBuf>,
        /// Runs per case (the study's 20).
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10_000))]
        runs: u64,
        #[arg(long, default_value_t = 3_000, value_parser = clap::value_parser!(u64).range(1..))]
        budget: u64,
        #[arg(long, default_value_t = problem::PLACEMENT_ITERATIONS, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
        iterations: usize,
        #[arg(long, default_value_t = problem::PLACEMENT_TIMEOUT_SECONDS)]
        timeout: f64,
        /// As for `run`: let the fronts hold settings worse than the start on an organ.
        #[arg(long)]
        allow_worse_than_start: bool,
        /// Each study is named NAME-CASE.
        #[arg(long, default_value = "experiment")]
        name: String,
    },
}

#[derive(Subcommand)]
enum Bench {
    /// The coordinator's own cost: evaluations dispatched and persisted per second, and its
    /// CPU per evaluation, with local worker processes on a trivial problem.
    Coordinator {
        #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..=256))]
        workers: u64,
        #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
        budget: u64,
        #[command(flatten)]
        problem: ProblemArgs,
        /// Scratch directory for the database (default: a temporary one).
        #[arg(long)]
        dir: Option<PathBuf>,
    },
    /// MAMaLGaM on problems with known Pareto fronts: hypervolume relative to the true front.
    Optimizer {
        /// Problems, comma-separated: zdt1, zdt2, zdt3, zdt4, zdt6, elli1.
        #[arg(long, value_delimiter = ',', default_value = "zdt1")]
        problem: Vec<Kind>,
        /// Number of decision variables.
        #[arg(long, default_value_t = 10)]
        dims: usize,
        /// Evaluations per run; several, comma-separated, give one table row each.
        #[arg(long, value_delimiter = ',', default_value = "3000")]
        budget: Vec<u64>,
        /// Number of seeded runs (seeds 1..=N).
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
        seeds: u64,
        /// Write each seed's final non-dominated set as DIR/<problem>-<seed>.csv
        /// (DIR/<budget>/<problem>-<seed>.csv with several budgets).
        #[arg(long, value_name = "DIR")]
        front_out: Option<PathBuf>,
        /// Override the population-size rule.
        #[arg(long)]
        population: Option<usize>,
        /// Override the number of clusters (default: objectives + 3).
        #[arg(long)]
        clusters: Option<usize>,
        /// Threads for independent seeds (default: available cores).
        #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=brachyfit_fem::parallel::MAX_THREADS))]
        threads: Option<usize>,
    },
    /// The FEM engine's default solve on a procedural scene of the study's size (and
    /// multiples), median wall time split by phase; ends with one JSON line.
    Sim {
        /// Multiples of the study's number of tetrahedra, comma-separated (0.05 to 16).
        #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
        scale: Vec<f64>,
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
        repeats: u64,
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=brachyfit_fem::parallel::MAX_THREADS))]
        threads: u64,
        /// The external force on the vagina-uterus (N), `FX,FY,FZ`; the scene's own by default.
        /// Solves that crawl show up at some directions and not at others.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        force: Option<Vec<f64>>,
        /// The rigid surface in the uterine lumen.
        #[arg(long, value_enum, default_value_t = ApplicatorArg::Rod)]
        applicator: ApplicatorArg,
        /// Fix the organs' bases in z only, as the study does, without the 3 mm anchors that
        /// every prepared scene has: the organs can then slide and turn in the axial plane,
        /// held only by contact.
        #[arg(long)]
        study_base: bool,
    },
    /// Explicit and implicit integration over Young's modulus and time step on a hollow shell:
    /// where each diverges, against the predicted critical step (CSV and SVG in DIR).
    Stability {
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
    /// Seconds per evaluation against Dice error: a built-in phantom prepared at several
    /// mesh resolutions and simulated at three parameter settings, quasi-statically at
    /// several tolerances and, on the mesh nearest the default, by implicit Euler and by the
    /// study's explicit Euler, each compared with the finest, tightest quasi-static run.
    /// Writes OUT/accuracy.csv and the chart OUT/accuracy.png and .svg (Gmsh needed).
    Accuracy {
        /// The folder to create (must not exist).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        #[arg(long, default_value = "patient1-utrecht")]
        case: String,
        /// Mesh resolutions: outer-wall vertices relative to the default.
        #[arg(long, value_delimiter = ',', default_values_t = [0.7, 1.0, 1.4, 2.0])]
        resolutions: Vec<f64>,
        /// Force-residual tolerances of the quasi-static runs.
        #[arg(long, value_delimiter = ',', default_values_t = [1e-3, 1e-6, 1e-9])]
        tolerances: Vec<f64>,
    },
    /// The FEM validation problems (sphere, cantilever, contact) as tables.
    Validate,
    /// The phantom's organs from label map to tetrahedral mesh (Gmsh needed): resolution,
    /// element quality and time per organ; ends with one JSON line.
    Mesh {
        /// The uterine canal's length (mm), the tandem's.
        #[arg(long, default_value_t = 40.0)]
        canal: f64,
    },
    /// One evaluation's objectives: both organs voxelised on the full planning grid and
    /// scored by Dice, median wall time; ends with one JSON line.
    Dice {
        #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..))]
        repeats: u64,
    },
}

/// `brachyfit_fem::generate::Applicator` on the command line.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum ApplicatorArg {
    /// A capsule along the organ's axis (the default scene).
    Rod,
    /// A tandem with two ovoids beside it, as in the study.
    TandemAndOvoids,
}

impl From<ApplicatorArg> for brachyfit_fem::generate::Applicator {
    fn from(a: ApplicatorArg) -> Self {
        match a {
            ApplicatorArg::Rod => Self::Rod,
            ApplicatorArg::TandemAndOvoids => Self::TandemAndOvoids,
        }
    }
}

/// `NAME=VALUE` with a finite value.
fn setting(s: &str) -> Result<(String, f64)> {
    let (name, value) =
        s.split_once('=').with_context(|| format!("--params: `{s}` is not NAME=VALUE (e.g. force_x=-40)"))?;
    let v: f64 = value
        .trim()
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite())
        .with_context(|| format!("--params: `{name}` needs a finite number, got `{value}`"))?;
    Ok((name.trim().to_string(), v))
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn logging(default: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default.into()))
        .with_writer(std::io::stderr)
        .init();
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread().enable_all().build()?)
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Bench(Bench::Sim { scale, repeats, threads, force, applicator, study_base }) => {
            logging("warn");
            // Below 0.05 the generator's shells keep their coarsest mesh, and far above 16
            // the scene outgrows the memory of the machines it is measured on.
            if let Some(s) = scale.iter().find(|s| !(0.05..=16.0).contains(*s)) {
                anyhow::bail!("--scale: every multiple of the study's mesh must be from 0.05 to 16, got {s}");
            }
            let force = match force.as_deref() {
                None => None,
                Some([x, y, z]) if [x, y, z].iter().all(|c| c.is_finite()) => Some([*x, *y, *z]),
                Some(f) => anyhow::bail!("--force: three finite components in N (FX,FY,FZ), got {f:?}"),
            };
            let scene = bench::sim::SceneChoice { force, applicator: applicator.into(), study_base };
            let rows = bench::sim::run(&scale, repeats as usize, threads as usize, &scene)?;
            print!("{}", bench::sim::table(&rows));
            println!("{}", serde_json::json!({ "bench": "sim", "threads": threads, "rows": rows }));
            Ok(())
        }
        Command::Bench(Bench::Accuracy { out, case, resolutions, tolerances }) => {
            logging("warn");
            let o = bench::accuracy::Options { case, resolutions, tolerances, ..Default::default() };
            let b = bench::accuracy::run(&o, &out)?;
            print!("{}", bench::accuracy::table(&b));
            println!(
                "{}",
                serde_json::json!({"out": out, "meshes": b.meshes, "settings": b.settings, "reference": {"resolution": b.reference.0, "method": b.reference.1}, "seconds": b.seconds, "rows": b.rows})
            );
            Ok(())
        }
        Command::Bench(Bench::Stability { out }) => {
            let (rows, predictions) = bench::stability::run(&bench::stability::Options::default(), &out)?;
            println!("E (N/mm^2)  c_d (mm/s)  h_min (mm)  predicted h_crit (s)  k     first explicit failure (s)");
            for p in &predictions {
                println!(
                    "{:<10}  {:<10.3e}  {:<10.3}  {:<20.3e}  {:<4.2}  {}",
                    p.youngs_modulus,
                    p.wave_speed,
                    p.h_min,
                    p.critical_step,
                    p.k,
                    p.first_failure.map_or("none".into(), |h| format!("{h:.1e}"))
                );
            }
            let failed = |m: &str| rows.iter().filter(|r| r.method == m && r.status != "converged").count();
            let total = |m: &str| rows.iter().filter(|r| r.method == m).count();
            for m in ["quasi-static", "explicit-lumped", "explicit-consistent", "implicit-euler"] {
                println!("{m}: {} of {} runs failed", failed(m), total(m));
            }
            println!("{}", serde_json::json!({ "bench": "stability", "predictions": predictions, "out": out }));
            Ok(())
        }
        Command::Bench(Bench::Mesh { canal }) => {
            if !(canal.is_finite() && canal > 0.0) {
                anyhow::bail!("--canal: a positive length in mm, got {canal}");
            }
            let f = bench::mesh::run(canal)?;
            println!("organ          nodes   tets  min dihedral  under 10 deg  volume mm^3  lumen mm^3  seconds");
            for r in &f.rows {
                println!(
                    "{:<13}  {:>5}  {:>5}  {:>12.1}  {:>12}  {:>11.0}  {:>10.0}  {:>7.2}",
                    r.organ,
                    r.nodes,
                    r.tets,
                    r.min_dihedral,
                    r.below_10_degrees,
                    r.volume,
                    r.lumen.unwrap_or(0.0),
                    r.seconds
                );
            }
            println!(
                "cavity wall: {} vertices in {:.2} s; {} crossing triangle pairs; {:.2} s in all",
                f.cavity_vertices, f.cavity_seconds, f.crossings, f.total_seconds
            );
            println!("{}", serde_json::json!({ "bench": "mesh", "figures": f }));
            Ok(())
        }
        Command::Bench(Bench::Dice { repeats }) => {
            let f = bench::dice::run(repeats as usize)?;
            println!(
                "grid {:?}, {} + {} triangles: median {:.2} ms per evaluation (both organs), targets prepared once in {:.1} ms; Dice {:.4}, {:.4}",
                f.grid,
                f.triangles[0],
                f.triangles[1],
                1e3 * f.median_seconds,
                1e3 * f.target_seconds,
                f.dice[0],
                f.dice[1]
            );
            println!("{}", serde_json::json!({ "bench": "dice", "figures": f }));
            Ok(())
        }
        Command::Bench(Bench::Validate) => {
            print!("{}", bench::validate::run());
            Ok(())
        }
        Command::Bench(Bench::Coordinator { workers, budget, problem, dir }) => {
            logging("warn");
            if problem.is_placement() {
                anyhow::bail!("bench coordinator measures the coordinator on a benchmark problem, not a placement");
            }
            let spec = problem.problem()?.spec;
            let f = runtime()?.block_on(bench::coordinator::run(spec, budget, workers as usize, dir))?;
            println!("workers  evaluations  seconds  evals/s  coordinator_cpu_s  cpu_us/eval");
            println!(
                "{:>7}  {:>11}  {:>7.2}  {:>7.0}  {:>17.2}  {:>11.1}",
                f.workers,
                f.evaluations,
                f.seconds,
                f.evaluations_per_second,
                f.coordinator_cpu_seconds,
                f.coordinator_cpu_microseconds_per_evaluation
            );
            println!("{}", serde_json::json!({ "bench": "coordinator", "figures": f }));
            Ok(())
        }
        Command::Serve { listen, db, token_file, lease_timeout_ms, heartbeat_ms, tls_cert, tls_key } => {
            // A shorter lease alone brings its heartbeat down with it: three beats a lease,
            // never under the workers' floor of 100 ms (hence the lease's least, 300 ms).
            let heartbeat_ms = heartbeat_ms.unwrap_or((lease_timeout_ms / 3).min(5_000));
            if heartbeat_ms >= lease_timeout_ms {
                anyhow::bail!(
                    "--heartbeat-ms {heartbeat_ms} must be shorter than --lease-timeout-ms {lease_timeout_ms}: \
                     every lease would expire between its worker's heartbeats"
                );
            }
            logging("info");
            let token_file = token_file.unwrap_or_else(|| daemon::default_token_file(&db));
            runtime()?.block_on(daemon::serve(daemon::ServeOptions {
                listen,
                db,
                token_file,
                lease_timeout: Duration::from_millis(lease_timeout_ms),
                heartbeat: Duration::from_millis(heartbeat_ms),
                tls: tls_cert.zip(tls_key),
            }))
        }
        Command::Run { problem, budget, seed, db, workers, worker_batch } => {
            logging("warn");
            let (problem, budget) = if problem.given() {
                (problem.problem()?, budget.unwrap_or(3_000))
            } else {
                problem.check()?;
                let scene = cases::builtin_scene(std::path::Path::new("."))?;
                (problem.placement(&scene)?, budget.unwrap_or(cases::BUILTIN_BUDGET))
            };
            let worker_batch = worker_batch.unwrap_or(if problem.spec.scene().is_some() { 1 } else { 4 });
            runtime()?.block_on(daemon::run(daemon::RunOptions {
                problem,
                budget,
                seed,
                db,
                workers: workers as usize,
                worker_batch,
            }))
        }
        Command::Study(Study::Submit { remote, problem, budget, seeds, name }) => {
            let problem = problem.problem()?;
            runtime()?.block_on(daemon::submit_study(&remote.get(), &name, &problem, &seeds, budget))
        }
        Command::Study(Study::Experiment {
            remote,
            scenes,
            cases: dirs,
            runs,
            budget,
            iterations,
            timeout,
            allow_worse_than_start,
            name,
        }) => {
            check_timeout(timeout)?;
            if scenes.is_empty() && dirs.is_empty() {
                anyhow::bail!("an experiment needs at least one --scene or --case");
            }
            let mut paths = scenes;
            for dir in &dirs {
                paths.push(cases::prepare_beside(dir)?);
            }
            let problems = paths
                .iter()
                .map(|p| cases::placement(p, iterations, timeout, !allow_worse_than_start))
                .collect::<Result<Vec<_>>>()?;
            let seeds: Vec<u64> = (1..=runs).collect();
            let rt = runtime()?;
            for problem in &problems {
                let case = match &problem.spec {
                    ProblemSpec::Placement { case, .. } => case.as_str(),
                    _ => "case",
                };
                rt.block_on(daemon::submit_study(&remote.get(), &format!("{name}-{case}"), problem, &seeds, budget))?;
            }
            Ok(())
        }
        Command::Status { remote } => {
            let status = runtime()?.block_on(daemon::status(&remote.get()))?;
            daemon::print_status(&status);
            Ok(())
        }
        Command::Health { coordinator, ca_file } => {
            let status = runtime()?.block_on(daemon::health(&coordinator, ca_file.as_deref()))?;
            println!("{status}");
            Ok(())
        }
        Command::Phantom { case, out } => {
            logging("warn");
            cases::phantom(&case, &out)
        }
        Command::Prepare { case, out, export, resolution } => {
            logging("warn");
            cases::prepare(&case, &out, export.as_deref(), resolution)
        }
        Command::Simulate { scene, params, out, iterations, timeout, threads } => {
            logging("warn");
            check_timeout(timeout)?;
            let settings = params.iter().map(|s| setting(s)).collect::<Result<Vec<_>>>()?;
            // A name given twice is a typo in a long line, not an override: which value was
            // meant cannot be told.
            for (i, (name, _)) in settings.iter().enumerate() {
                if settings[..i].iter().any(|(earlier, _)| earlier == name) {
                    anyhow::bail!("--params: `{name}` is given twice");
                }
            }
            let limits = brachyfit_case::evaluation::Limits {
                iterations,
                wall_clock: Duration::from_secs_f64(timeout),
                threads: threads as usize,
            };
            cases::simulate(&scene, &settings, &out, limits)
        }
        Command::Report { db, out, solution, allow_failed, threads } => {
            logging("warn");
            let solution =
                solution.map(|s| s.parse()).transpose().map_err(|e: String| anyhow::anyhow!("--solution: {e}"))?;
            let threads =
                threads.map_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()), |t| t as usize);
            runtime()?.block_on(brachyfit_coordinator::report::report(brachyfit_coordinator::report::ReportOptions {
                db,
                out,
                solution,
                allow_failed,
                threads,
            }))
        }
        Command::Export { db, run, what, out } => runtime()?.block_on(daemon::export(&db, run, &what, &out)),
        Command::Bench(Bench::Optimizer { problem, dims, budget, seeds, front_out, population, clusters, threads }) => {
            let opts = bench::optimizer::Options {
                problems: problem,
                dims,
                budgets: budget,
                seeds,
                front_out,
                population_size: population,
                clusters,
                threads: threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
            };
            let rows = bench::optimizer::run(&opts)?;
            print!("{}", bench::optimizer::table(&rows));
            println!(
                "{}",
                serde_json::json!({ "bench": "optimizer", "reference": bench::optimizer::REFERENCE, "rows": rows })
            );
            Ok(())
        }
    }
}
