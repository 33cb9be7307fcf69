//! Training throughput of the estimator against the PyTorch eager reference, step by step.
//!
//! One step = `PoseNet::forward(.., train = true)` (dropout on), [`estimator_loss`]
//! (w = 0.015, not the refine phase) summed over the batch, `Adam::zero_grad` + backward,
//! `Adam::step` (lr 1e-4). Presets `small` (80x80 crop, M = 200 model points) and `paper-lm`
//! (120x120, M = 500), B = 1 and B = 8, fusion v2 by default, two loss cases: `add` (every
//! element non-symmetric, ordered ADD) and `adds` (every element symmetric, ADD-S matching).
//!
//! The PyTorch peer is `tools/reference/bench_train.py --serve` (cfnet's PoseNet with the same
//! widths and parameter count, `loss_ref.loss_calculation` per sample summed, which is the
//! reference's gradient accumulation, and `torch.optim.Adam`), one process for the whole run,
//! driven over stdin. The two alternate step by step (a Rust step, a PyTorch step, ...) on the
//! same thread count, so a change in the machine's load hits both alike; without the project
//! virtualenv only the Rust figures are printed.
//!
//! `cargo bench -p cfpose-net --bench train_step [-- --threads 1,2 --presets small,paper-lm
//!  --batches 1,8 --cases add,adds --fusion v2 --reps-small 10 --reps-lm 5 --warmup 1
//!  --m-small 200 --m-lm 500 --no-python]`
//!
//! Figures are per sample (step time / B): the median over the repetitions after the warm-up of
//! the whole step and of each part (forward, loss, backward incl. zero_grad, adam), and the
//! samples per second of the median step. "ratio" is Rust / PyTorch of the medians (< 1: Rust
//! is faster); "pair ratio" is the median of the per-repetition ratios of neighbouring steps.
//! The load average is printed with each block.

// A benchmark may stop at the first broken fixture.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};

use cfpose_net::model::quaternion_to_matrix;
use cfpose_net::model::{Fusion, ModelConfig, PoseNet, count_parameters};
use cfpose_net::optim::Adam;
use common::{STEP_PARTS as PARTS, StepInputs, median, train_step as step};
use tch::{Device, Kind, Tensor, nn::VarStore};

#[path = "common/mod.rs"]
mod common;

/// The reference's learning rate.
const LR: f64 = 1e-4;
const CPU: (Kind, Device) = (Kind::Float, Device::Cpu);

struct Opts {
    threads: Vec<usize>,
    presets: Vec<String>,
    batches: Vec<i64>,
    cases: Vec<String>,
    fusion: Fusion,
    reps_small: usize,
    reps_lm: usize,
    warmup: usize,
    m_small: i64,
    m_lm: i64,
    python: bool,
}

impl Opts {
    fn parse() -> Self {
        let args: Vec<String> = std::env::args().collect();
        let get = |name: &str, default: &str| -> String {
            args.iter()
                .position(|a| a == name)
                .and_then(|i| args.get(i + 1))
                .cloned()
                .unwrap_or_else(|| default.to_owned())
        };
        let list = |name: &str, default: &str| -> Vec<String> {
            get(name, default)
                .split(',')
                .map(|s| s.trim().to_owned())
                .collect()
        };
        let num = |name: &str, default: &str| -> i64 {
            get(name, default)
                .parse()
                .unwrap_or_else(|_| panic!("{name}: expected an integer"))
        };
        let o = Self {
            threads: list("--threads", "1,2")
                .iter()
                .map(|s| s.parse().expect("--threads: integers"))
                .collect(),
            presets: list("--presets", "small,paper-lm"),
            batches: list("--batches", "1,8")
                .iter()
                .map(|s| s.parse().expect("--batches: integers"))
                .collect(),
            cases: list("--cases", "add,adds"),
            fusion: get("--fusion", "v2").parse().expect("--fusion"),
            reps_small: num("--reps-small", "10") as usize,
            reps_lm: num("--reps-lm", "5") as usize,
            warmup: num("--warmup", "1") as usize,
            m_small: num("--m-small", "200"),
            m_lm: num("--m-lm", "500"),
            python: !args.iter().any(|a| a == "--no-python"),
        };
        for c in &o.cases {
            assert!(
                c == "add" || c == "adds",
                "--cases: expected add or adds, got {c:?}"
            );
        }
        o
    }
}

/// The model config, crop side, model points and repetitions of a preset.
fn preset(name: &str, o: &Opts) -> (ModelConfig, i64, i64, usize) {
    match name {
        "small" => (ModelConfig::small(), 80, o.m_small, o.reps_small),
        "paper-lm" => (ModelConfig::paper_lm(), 120, o.m_lm, o.reps_lm),
        _ => panic!("--presets: expected small or paper-lm, got {name:?}"),
    }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_owned))
        .unwrap_or_else(|| "?".into())
}

/// The recipe of `bench_train.py::make_inputs`: model points in a 0.2 m box, the target under a
/// random pose near z = 0.8, the cloud on the target with 1 cm noise.
fn inputs(cfg: &ModelConfig, b: i64, m: i64, crop: i64) -> StepInputs {
    let n = cfg.num_points;
    let img = Tensor::randn([b, 3, crop, crop], CPU);
    let model_points = (Tensor::rand([b, m, 3], CPU) - 0.5) * 0.2;
    let rot = quaternion_to_matrix(&Tensor::randn([b, 4], CPU)); // [B, 3, 3]
    let centre = Tensor::from_slice(&[0.0f32, 0.0, 0.8]).view([1, 3]);
    let trans = centre + Tensor::randn([b, 3], CPU) * 0.1;
    let target = model_points.bmm(&rot.transpose(1, 2)) + trans.unsqueeze(1);
    let idx = Tensor::randint(m, [n], (Kind::Int64, Device::Cpu));
    let points = target.index_select(1, &idx) + Tensor::randn([b, n, 3], CPU) * 0.01;
    let choose = Tensor::randperm(crop * crop, (Kind::Int64, Device::Cpu))
        .narrow(0, 0, n)
        .sort(0, false)
        .0
        .view([1, 1, n])
        .repeat([b, 1, 1]);
    let obj = Tensor::randint(cfg.num_objects, [b], (Kind::Int64, Device::Cpu));
    StepInputs {
        img,
        points,
        choose,
        obj,
        model_points,
        target,
    }
}

/// The PyTorch peer in `--serve` mode.
struct Peer {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Peer {
    fn start() -> Option<Self> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let py = root.join(".venv/bin/python");
        if !py.exists() {
            println!("(no .venv/bin/python: the PyTorch reference is not run)");
            return None;
        }
        let mut child = Command::new(py)
            .arg(root.join("tools/reference/bench_train.py"))
            .arg("--serve")
            .env("PYTHONWARNINGS", "ignore")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .map_err(|e| println!("(the PyTorch reference did not start: {e})"))
            .ok()?;
        let stdin = child.stdin.take()?;
        let stdout = BufReader::new(child.stdout.take()?);
        Some(Self {
            child,
            stdin,
            stdout,
        })
    }

    /// Sends one command and returns the `key=value` fields of its answer line (which starts
    /// with `reply`).
    fn call(&mut self, cmd: &str, reply: &str) -> BTreeMap<String, String> {
        writeln!(self.stdin, "{cmd}").expect("write to bench_train.py");
        self.stdin.flush().expect("write to bench_train.py");
        loop {
            let mut line = String::new();
            let n = self
                .stdout
                .read_line(&mut line)
                .expect("read bench_train.py");
            assert!(n > 0, "bench_train.py exited during {cmd:?}");
            if let Some(rest) = line.trim().strip_prefix(reply) {
                return rest
                    .split_whitespace()
                    .filter_map(|f| f.split_once('='))
                    .map(|(k, v)| (k.to_owned(), v.to_owned()))
                    .collect();
            }
            print!("  (bench_train.py) {line}");
        }
    }

    fn step(&mut self, case: &str) -> [f64; 4] {
        let kv = self.call(&format!("step {case}"), "STEP");
        PARTS.map(|p| kv[p].parse().expect("STEP field"))
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "quit");
        let _ = self.stdin.flush();
        let _ = self.child.wait();
    }
}

/// Per-sample medians in ms of one side's repetitions.
#[derive(Debug, Clone, Copy)]
struct Figures {
    total: f64,
    parts: [f64; 4],
    min: f64,
    max: f64,
}

impl Figures {
    fn of(runs: &[[f64; 4]], b: i64) -> Self {
        let ms = |v: f64| v * 1e3 / b as f64;
        let totals: Vec<f64> = runs.iter().map(|r| ms(r.iter().sum())).collect();
        let mut parts = [0.0; 4];
        for (i, p) in parts.iter_mut().enumerate() {
            *p = median(runs.iter().map(|r| ms(r[i])).collect());
        }
        Self {
            total: median(totals.clone()),
            parts,
            min: totals.iter().copied().fold(f64::INFINITY, f64::min),
            max: totals.iter().copied().fold(0.0, f64::max),
        }
    }

    fn line(&self) -> String {
        let parts: Vec<String> = PARTS
            .iter()
            .zip(self.parts)
            .map(|(n, v)| format!("{n} {v:.2}"))
            .collect();
        format!(
            "{:8.2} ms/sample ({:6.2} samples/s; min {:.2}, max {:.2}) | {}",
            self.total,
            1e3 / self.total,
            self.min,
            self.max,
            parts.join(" | ")
        )
    }
}

struct Row {
    rust: Figures,
    torch: Option<(Figures, f64)>,
    load: String,
}

/// (threads, preset, batch, case) → figures.
type Table = BTreeMap<(usize, String, i64, String), Row>;

/// One (threads, preset) block; returns the Rust and PyTorch parameter counts.
fn run_block(
    o: &Opts,
    threads: usize,
    name: &str,
    peer: &mut Option<Peer>,
    table: &mut Table,
) -> (i64, Option<i64>) {
    let (cfg, crop, m, reps) = preset(name, o);
    let cfg = cfg.with_fusion(o.fusion);
    tch::set_num_threads(threads as i32);
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let net = PoseNet::new(&vs.root(), &cfg).unwrap();
    let params = count_parameters(&vs);
    let mut opt = Adam::new(&vs, LR);
    let py_params = peer.as_mut().map(|p| {
        let kv = p.call(
            &format!("build {name} {} {threads} {m}", o.fusion),
            "PARAMS",
        );
        kv["estimator"].parse::<i64>().expect("PARAMS estimator")
    });
    println!(
        "{name} (N={}, {} obj), fusion {}, crop {crop}x{crop}, M={m}, threads {} (tch), \
         estimator params Rust {params} / PyTorch {}, median of {reps} after {} warm-up, \
         loadavg {}",
        cfg.num_points,
        cfg.num_objects,
        o.fusion,
        tch::get_num_threads(),
        py_params.map_or("-".into(), |p| p.to_string()),
        o.warmup,
        loadavg()
    );
    for &b in &o.batches {
        let x = inputs(&cfg, b, m, crop);
        if let Some(p) = peer.as_mut() {
            p.call(&format!("inputs {b}"), "OK");
        }
        for case in &o.cases {
            let symmetric = vec![case == "adds"; b as usize];
            let (mut rs, mut ps) = (Vec::new(), Vec::new());
            for rep in 0..o.warmup + reps {
                let r = step(&net, &mut opt, &x, &symmetric);
                let p = peer.as_mut().map(|p| p.step(case));
                if rep >= o.warmup {
                    rs.push(r);
                    ps.extend(p);
                }
            }
            let rust = Figures::of(&rs, b);
            let torch = (!ps.is_empty()).then(|| {
                let pair = median(
                    rs.iter()
                        .zip(&ps)
                        .map(|(r, p)| r.iter().sum::<f64>() / p.iter().sum::<f64>())
                        .collect(),
                );
                (Figures::of(&ps, b), pair)
            });
            let load = loadavg();
            println!("  B={b} {case:4} Rust    {} (loadavg {load})", rust.line());
            if let Some((t, pair)) = &torch {
                println!(
                    "  B={b} {case:4} PyTorch {}; ratio {:.2}, pair ratio {pair:.2}",
                    t.line(),
                    rust.total / t.total
                );
            }
            table.insert(
                (threads, name.to_owned(), b, case.clone()),
                Row { rust, torch, load },
            );
        }
    }
    (params, py_params)
}

fn main() {
    let o = Opts::parse();
    println!(
        "train_step: threads {:?}, presets {:?}, B {:?}, cases {:?}, fusion {}, cpus {}, \
         loadavg {}",
        o.threads,
        o.presets,
        o.batches,
        o.cases,
        o.fusion,
        std::thread::available_parallelism().map_or(0, usize::from),
        loadavg()
    );
    let mut peer = if o.python { Peer::start() } else { None };
    let mut table = Table::new();
    let mut params = BTreeMap::new();
    for &t in &o.threads {
        for name in &o.presets {
            let counts = run_block(&o, t, name, &mut peer, &mut table);
            params.entry(name.clone()).or_insert(counts);
        }
    }
    drop(peer);
    println!(
        "\nSummary, ms per sample (median): ratio = Rust / PyTorch (< 1: Rust faster), pair = \
         median per-step ratio"
    );
    for (name, (rp, pp)) in &params {
        let verdict = match pp {
            Some(p) if p == rp => "equal",
            Some(_) => "DIFFERENT",
            None => "PyTorch not run",
        };
        println!(
            "  params {name} {}: Rust {rp}, PyTorch {} ({verdict})",
            o.fusion,
            pp.map_or("-".into(), |p| p.to_string())
        );
    }
    for ((t, name, b, case), row) in &table {
        let r = &row.rust;
        let head = format!("  {name:8} B={b} {case:4} threads={t}:");
        match &row.torch {
            Some((p, pair)) => {
                let ratio = r.total / p.total;
                println!(
                    "{head} Rust {:8.2} ms ({:6.2}/s), PyTorch {:8.2} ms ({:6.2}/s), ratio \
                     {ratio:.2}, pair {pair:.2}, {} (loadavg {})",
                    r.total,
                    1e3 / r.total,
                    p.total,
                    1e3 / p.total,
                    if ratio <= 1.0 {
                        "Rust faster"
                    } else {
                        "RUST SLOWER"
                    },
                    row.load
                );
                if ratio > 1.0 {
                    println!("      Rust    {}", r.line());
                    println!("      PyTorch {}", p.line());
                }
            }
            None => println!(
                "{head} Rust {:8.2} ms ({:6.2}/s) (loadavg {})",
                r.total,
                1e3 / r.total,
                row.load
            ),
        }
    }
    println!("loadavg at the end {}", loadavg());
}
