//! The runtime's latency, side by side in one run on the committed PASTEL: the same closed-loop
//! rollouts (the paper's three specs, seeded initial states, 30 steps) through the native
//! decoder (f32, f16 and int8 matrices), tract and ONNX Runtime (one intra-op thread), and
//! Python's `onnxruntime` on the same ONNX files; guidance with K = 8 and every candidate
//! imagined; then the KV cache against recomputing the prefix, the roofline (FLOPs per
//! step against this core's measured f32 peak, bytes against its measured bandwidth), and the
//! memory the native decoder needs.
//!
//! ```sh
//! cargo bench --bench runtime          # needs .ort/ (what .ci/run installs)
//! ```
//!
//! Prints numbers only; nothing here is a test. Machines differ about 2× in speed: read the
//! ratios, which come from one run.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use pastel::timed::Timed;
use pastel_export::data::scenario::Scenario;
use pastel_export::data::scenario::ScenarioSpec;
use pastel_rt::dynamics::DoubleIntegrator;
use pastel_rt::guidance::Guided;
use pastel_rt::policy::ort::Ort;
use pastel_rt::policy::tract::Tract;
use pastel_rt::policy::{Backend, Native, Planner, Policy};
use pastel_rt::rollout::rollout;
use pastel_rt::weights::{self, AlignedBytes, Encoding, Header, Weights};
use pastel_rt::{Decoder, KvCache, Prediction, Token, spec_encoder};
use rand::SeedableRng;

/// Initial states per spec.
const STARTS: usize = 10;
/// Timed passes over all the rollouts, after one warm-up pass.
const PASSES: usize = 3;
/// Guidance's candidates in the guided row.
const GUIDED_K: usize = 8;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(name: &str) -> Vec<u8> {
    std::fs::read(root().join("models").join(name)).expect("the committed models")
}

/// What one backend's rollouts took.
struct Timing {
    /// Nanoseconds of each `act` (the tokens of one control tick).
    acts: Vec<f64>,
    /// Nanoseconds of each full rollout (reset with the spec, 30 ticks).
    rollouts: Vec<f64>,
    /// The executed trajectories of the last pass (for the parity line).
    trajectories: Vec<Vec<[f64; 4]>>,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

/// A backend decoding one token at a time (the [`Backend::decode_block`] default), to time
/// the native decoder without its one weight pass per tick, in the same run.
struct OneByOne<B>(B);

impl<B: Backend> Backend for OneByOne<B> {
    type Error = B::Error;

    fn kind(&self) -> pastel_rt::weights::ModelKind {
        self.0.kind()
    }

    fn spec_token(&self) -> bool {
        self.0.spec_token()
    }

    fn capacity(&self) -> usize {
        self.0.capacity()
    }

    fn position(&self) -> usize {
        self.0.position()
    }

    fn start(
        &mut self,
        spec: &pastel_rt::policy::SpecTokens,
        scale: &pastel_stl::tokens::Scale<6>,
    ) -> Result<(), B::Error> {
        self.0.start(spec, scale)
    }

    fn decode(&mut self, token: Token) -> Result<Prediction, B::Error> {
        self.0.decode(token)
    }

    fn spec_embedding(&self) -> Option<&[f32]> {
        self.0.spec_embedding()
    }
}

/// Runs every (spec, start) rollout `PASSES` times after a warm-up, timing each tick.
fn time_rollouts<P: Policy>(
    policy: &mut P,
    robot: &DoubleIntegrator,
    specs: &[ScenarioSpec],
    starts: &[[f64; 4]],
) -> Timing
where
    P::Error: std::fmt::Debug,
{
    let mut t = Timing {
        acts: vec![],
        rollouts: vec![],
        trajectories: vec![],
    };
    let mut ticks = Timed::new(policy);
    for pass in 0..=PASSES {
        t.trajectories.clear();
        for (k, spec) in specs.iter().enumerate() {
            for start in &starts[k * STARTS..(k + 1) * STARTS] {
                let (mut states, mut actions) = (vec![[0.0; 4]; 31], vec![[0.0; 2]; 30]);
                ticks.clear();
                let begin = Instant::now();
                rollout(&mut ticks, robot, spec, *start, &mut states, &mut actions).unwrap();
                if pass > 0 {
                    t.rollouts.push(begin.elapsed().as_nanos() as f64);
                    t.acts
                        .extend(ticks.acts.iter().map(|d| d.as_nanos() as f64));
                }
                t.trajectories.push(states);
            }
        }
    }
    t.acts.sort_by(f64::total_cmp);
    t.rollouts.sort_by(f64::total_cmp);
    t
}

fn max_diff(a: &[Vec<[f64; 4]>], b: &[Vec<[f64; 4]>]) -> f64 {
    a.iter()
        .flatten()
        .flatten()
        .zip(b.iter().flatten().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Python's onnxruntime on the same files and rollouts (`benches/python/ort_rollout.py`):
/// per-tick nanoseconds, per-rollout nanoseconds and the trajectories, or why not.
fn python(
    specs: &[ScenarioSpec],
    starts: &[[f64; 4]],
    scale: &pastel_stl::tokens::Scale<6>,
) -> Result<Timing, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    // The spec encoder's inputs as the Rust backends make them, and the initial states.
    let per = spec_encoder::features_per_token(6);
    let mut features = vec![0.0_f32; specs.len() * 64 * per];
    let mut lengths = vec![];
    for (k, spec) in specs.iter().enumerate() {
        let n = spec.tokens().len();
        let rows = &mut features[k * 64 * per..(k * 64 + n) * per];
        spec_encoder::features(spec.tokens().as_slice(), scale, rows).map_err(|e| e.to_string())?;
        lengths.push(n as f32);
    }
    let write = |name: &str, v: &[f32]| {
        let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        std::fs::write(dir.path().join(name), bytes).map_err(|e| e.to_string())
    };
    write("features.f32", &features)?;
    write("lengths.f32", &lengths)?;
    let flat: Vec<f32> = starts.iter().flatten().map(|&v| v as f32).collect();
    write("starts.f32", &flat)?;
    let script = root().join("benches/python/ort_rollout.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(root().join("models"))
        .arg(dir.path())
        .arg(STARTS.to_string())
        .arg(PASSES.to_string())
        .env("PYTHONPATH", root().join(".ort"))
        .output()
        .map_err(|e| format!("python3: {e}"))?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    let read = |name: &str| -> Result<Vec<f64>, String> {
        let b = std::fs::read(dir.path().join(name)).map_err(|e| e.to_string())?;
        Ok(b.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect())
    };
    let mut acts = read("acts.f64")?;
    let mut rollouts = read("rollouts.f64")?;
    acts.sort_by(f64::total_cmp);
    rollouts.sort_by(f64::total_cmp);
    let states = read("states.f64")?;
    let trajectories = states
        .chunks_exact(31 * 4)
        .map(|r| {
            r.chunks_exact(4)
                .map(|s| [s[0], s[1], s[2], s[3]])
                .collect()
        })
        .collect();
    Ok(Timing {
        acts,
        rollouts,
        trajectories,
    })
}

/// Median nanoseconds of `f` over `n` runs.
fn median_ns(n: usize, mut f: impl FnMut()) -> f64 {
    let mut v: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_nanos() as f64
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[n / 2]
}

/// FLOPs (a multiply-add is 2) of the decoder's token at position `p`.
fn flops_at(h: &Header, p: usize) -> f64 {
    let (d, l) = (h.d_model as f64, h.n_layers as f64);
    let rows = (p + 1) as f64;
    // Per block: qkv 6d², attention 4·rows·d, output 2d², MLP 16d².
    let blocks = l * (24.0 * d * d + 4.0 * rows * d);
    // PASTEL's cross-attention: keys/values 4d², attention 4·rows·d, output 2d².
    let cross = if h.kind == pastel_rt::weights::ModelKind::Pastel {
        6.0 * d * d + 4.0 * rows * d
    } else {
        0.0
    };
    blocks + cross + 2.0 * d * (4.0 + 6.0)
}

/// This core's f32 multiply-add throughput with AVX2 where the core has it (separate multiply
/// and add, as the kernel): 12 × 8 independent accumulators, kept in registers, so latency
/// never limits it. (An AVX-512 build of this loop measured 2 GFLOP/s here: not a peak.)
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn peak_flops() -> f64 {
    let mut acc = [[0.0_f32; 8]; 12];
    let (a, b) = (black_box([1.000_001_f32; 8]), black_box([1e-7_f32; 8]));
    let (outer, inner) = (20_000_u64, 1_000);
    let t = Instant::now();
    for _ in 0..outer {
        let (a, b) = (black_box(a), black_box(b));
        for _ in 0..inner {
            for row in acc.iter_mut() {
                for ((r, x), y) in row.iter_mut().zip(&a).zip(&b) {
                    *r = *r * x + y;
                }
            }
        }
        acc = black_box(acc);
    }
    let s = t.elapsed().as_secs_f64();
    (outer * inner * 12 * 8 * 2) as f64 / s
}

/// Bytes per second this core reads from a buffer of `bytes` (16 independent sums, so the
/// adds keep up): about the weights' size, it stays in the 32 MiB L3 between passes; far
/// larger, it streams from memory.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn bandwidth(bytes: usize) -> f64 {
    let v = vec![1.0_f32; bytes / 4];
    let read = || {
        let mut acc = [0.0_f32; 16];
        for chunk in v.chunks_exact(16) {
            for (a, x) in acc.iter_mut().zip(chunk) {
                *a += x;
            }
        }
        black_box(acc);
    };
    read();
    (v.len() * 4) as f64 / (median_ns(7, read) / 1e9)
}

/// Bytes of weights one decode step reads: every decoder tensor (the spec encoder's run once
/// per spec), and one row of each position table.
fn bytes_per_token(weights: &Weights<'_>) -> f64 {
    let h = weights.header();
    let d = h.d_model as usize;
    h.layout()
        .filter(|t| !t.name.starts_with("spec."))
        .map(|t| {
            if t.name.starts_with("pos_") {
                d * 4
            } else {
                t.len() as usize * 4
            }
        })
        .sum::<usize>() as f64
}

fn main() {
    let s = Scenario::load(&root().join("scenarios/paper.toml")).unwrap();
    let robot = s.dynamics.system().unwrap();
    let horizon = s.dynamics.horizon;
    let names = ["phi1", "phi2", "phi3"];
    let specs: Vec<ScenarioSpec> = names.iter().map(|n| s.spec(n).unwrap()).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let starts: Vec<[f64; 4]> = (0..3 * STARTS)
        .map(|_| s.sample_initial(&mut rng).unwrap())
        .collect();
    let file = AlignedBytes::new(&read("pastel.pstw"));
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let header = *weights.header();
    let (decode, encoder) = (read("pastel.onnx"), read("pastel-spec.onnx"));
    let lib = std::env::var_os("ORT_DYLIB_PATH").map_or_else(
        || root().join(".ort/onnxruntime/capi/libonnxruntime.so.1.31.1"),
        PathBuf::from,
    );
    let env = pastel_rt::policy::ort::environment(Path::new(&lib)).expect("ONNX Runtime in .ort/");

    println!(
        "PASTEL (committed): d = {}, {} layers, {} heads, {} positions; {} rollouts of 30 steps \
         ({} specs × {STARTS} starts), {PASSES} timed passes",
        header.d_model,
        header.n_layers,
        header.n_heads,
        header.max_tokens(),
        3 * STARTS,
        names.len()
    );
    let mut storage = vec![0.0_f32; KvCache::required_len(&header)];
    let mut native =
        Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, horizon).unwrap();
    let native_t = time_rollouts(&mut native, &robot, &specs, &starts);
    let mut storage = vec![0.0_f32; KvCache::required_len(&header)];
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let mut one_by_one = Planner::new(
        OneByOne(Native::new(weights, &mut storage).unwrap()),
        &robot,
        horizon,
    )
    .unwrap();
    let one_by_one_t = time_rollouts(&mut one_by_one, &robot, &specs, &starts);
    // The same model with f16 matrices (converted here) and int8 ones (the committed file).
    let f16_file = AlignedBytes::new(&weights::convert(&weights, Encoding::F16).unwrap());
    let int8_file = AlignedBytes::new(&read("pastel-int8.pstw"));
    let mut encoded = Vec::new();
    for file in [&f16_file, &int8_file] {
        let weights = Weights::parse(file.as_bytes()).unwrap();
        let mut storage = vec![0.0_f32; KvCache::required_len(&header)];
        let mut planner =
            Planner::new(Native::new(weights, &mut storage).unwrap(), &robot, horizon).unwrap();
        encoded.push(time_rollouts(&mut planner, &robot, &specs, &starts));
    }
    let mut tract = Planner::new(
        Tract::new(&decode, Some(&encoder)).unwrap(),
        &robot,
        horizon,
    )
    .unwrap();
    let tract_t = time_rollouts(&mut tract, &robot, &specs, &starts);
    let mut ort = Planner::new(
        Ort::new(env, &decode, Some(&encoder)).unwrap(),
        &robot,
        horizon,
    )
    .unwrap();
    let ort_t = time_rollouts(&mut ort, &robot, &specs, &starts);
    let bounds = robot.channel_bounds();
    let scale =
        pastel_stl::tokens::Scale::new(horizon, bounds.map(|b| b.0), bounds.map(|b| b.1)).unwrap();
    let python_t = python(&specs, &starts, &scale);

    println!();
    println!(
        "| backend | tick p50 | tick p99 | tick max | rollout (median) | rollout vs native | max |Δ| vs native |"
    );
    println!("|---|---|---|---|---|---|---|");
    let native_rollout = percentile(&native_t.rollouts, 0.5);
    let line = |name: &str, t: &Timing| {
        let r = percentile(&t.rollouts, 0.5);
        println!(
            "| {name} | {:.1} µs | {:.1} µs | {:.1} µs | {:.2} ms | {:.2}× | {:.1e} |",
            percentile(&t.acts, 0.5) / 1e3,
            percentile(&t.acts, 0.99) / 1e3,
            t.acts.last().copied().unwrap_or(f64::NAN) / 1e3,
            r / 1e6,
            r / native_rollout,
            max_diff(&native_t.trajectories, &t.trajectories),
        );
    };
    line("native (pastel-rt), a tick's tokens in one pass", &native_t);
    line("native, one token at a time", &one_by_one_t);
    line("native, f16 matrices", &encoded[0]);
    line(
        "native, int8 matrices (models/pastel-int8.pstw)",
        &encoded[1],
    );
    line("tract 0.23.10", &tract_t);
    line("ort 2.0.0-rc.15 (ONNX Runtime 1.31.1, 1 thread)", &ort_t);
    match &python_t {
        Ok(t) => line("Python onnxruntime 1.31.1 (1 thread)", t),
        Err(e) => println!(
            "| Python onnxruntime | not run: {} |",
            e.lines().last().unwrap_or("")
        ),
    }
    // Guidance with K = 8, every candidate imagined (no early stop), over the first two starts
    // of each spec after a warm-up rollout: the mean tick of an episode.
    let guided_tick = {
        let weights = Weights::parse(file.as_bytes()).unwrap();
        let mut storage_a = vec![0.0_f32; KvCache::required_len(&header)];
        let mut storage_b = vec![0.0_f32; KvCache::required_len(&header)];
        let main = Planner::new(
            Native::new(weights, &mut storage_a).unwrap(),
            &robot,
            horizon,
        )
        .unwrap();
        let imagine = Planner::new(
            Native::new(weights, &mut storage_b).unwrap(),
            &robot,
            horizon,
        )
        .unwrap();
        let guided = Guided::new(main, imagine, robot, (GUIDED_K, 0.2, 0)).unwrap();
        let mut timed = Timed::new(guided);
        let (mut total, mut ticks) = (0.0, 0);
        for (k, spec) in specs.iter().enumerate() {
            for (i, start) in starts[k * STARTS..k * STARTS + 2].iter().enumerate() {
                let (mut states, mut actions) = (vec![[0.0; 4]; 31], vec![[0.0; 2]; 30]);
                timed.clear();
                rollout(&mut timed, &robot, spec, *start, &mut states, &mut actions).unwrap();
                if k + i > 0 {
                    total += timed.acts.iter().map(|d| d.as_nanos() as f64).sum::<f64>();
                    ticks += timed.acts.len();
                }
            }
        }
        total / ticks as f64
    };
    println!();
    println!(
        "guided, K = {GUIDED_K}, every candidate imagined (native): {:.2} ms a tick (mean of 5 \
         episodes)",
        guided_tick / 1e6
    );
    if let Ok(python) = &python_t {
        println!(
            "guided K = {GUIDED_K} tick against Python onnxruntime's bare tick p50: {:.1}×",
            guided_tick / percentile(&python.acts, 0.5)
        );
    }
    if let Ok(python) = &python_t {
        let tick = |t: &Timing| percentile(&t.acts, 0.5);
        println!();
        println!(
            "native tick p50 against Python onnxruntime's: {:.3}× (one token at a time: {:.3}×; \
             f16: {:.3}×; int8: {:.3}×)",
            tick(&native_t) / tick(python),
            tick(&one_by_one_t) / tick(python),
            tick(&encoded[0]) / tick(python),
            tick(&encoded[1]) / tick(python),
        );
    }
    println!(
        "weight file: f32 {} bytes, f16 {} bytes ({:.3}×), int8 {} bytes ({:.3}×)",
        file.as_bytes().len(),
        f16_file.as_bytes().len(),
        f16_file.as_bytes().len() as f64 / file.as_bytes().len() as f64,
        int8_file.as_bytes().len(),
        int8_file.as_bytes().len() as f64 / file.as_bytes().len() as f64,
    );

    // The KV cache against recomputing the prefix, native decoder, timestep t's three tokens.
    let weights = Weights::parse(file.as_bytes()).unwrap();
    let decoder = Decoder::new(weights);
    let mut buf = vec![0.0_f32; KvCache::required_len(&header)];
    let mut cache = KvCache::new(&header, &mut buf).unwrap();
    let spec = specs[0].tokens();
    let tokens = |t: usize| {
        let s = [1.0 + 0.2 * t as f32, 1.0, 0.2, 0.0];
        [Token::Spec, Token::State(s), Token::Action([0.1, 0.0])]
    };
    let prefix = |cache: &mut KvCache<'_>, upto: usize| {
        decoder.load_spec(cache, spec, &scale).unwrap();
        for t in 0..upto {
            for tok in tokens(t) {
                decoder.step(cache, tok).unwrap();
            }
        }
    };
    println!();
    println!("| timestep t | with the KV cache | recomputing the prefix | ratio |");
    println!("|---|---|---|---|");
    let (mut cached_sum, mut recompute_sum) = (0.0, 0.0);
    for t in 0..31 {
        // Cached: the prefix is in place; time the three tokens of step t on a copy.
        prefix(&mut cache, t);
        let mut copy_buf = vec![0.0_f32; KvCache::required_len(&header)];
        let copy_only = median_ns(9, || {
            let mut copy = KvCache::new(&header, &mut copy_buf).unwrap();
            cache.copy_into(&mut copy).unwrap();
        });
        let cached = median_ns(9, || {
            let mut copy = KvCache::new(&header, &mut copy_buf).unwrap();
            cache.copy_into(&mut copy).unwrap();
            for tok in tokens(t) {
                black_box(decoder.step(&mut copy, tok).unwrap());
            }
        });
        let cached = (cached - copy_only).max(1.0);
        // Recomputing: every token of steps 0..=t from an empty cache (the spec's embedding
        // kept, as a recomputing decoder would).
        let recompute = median_ns(3, || {
            let mut fresh = KvCache::new(&header, &mut copy_buf).unwrap();
            cache.copy_into(&mut fresh).unwrap();
            fresh.rewind();
            for u in 0..=t {
                for tok in tokens(u) {
                    black_box(decoder.step(&mut fresh, tok).unwrap());
                }
            }
        });
        let recompute = (recompute - copy_only).max(1.0);
        cached_sum += cached;
        recompute_sum += recompute;
        if t % 5 == 0 || t == 30 {
            println!(
                "| {t} | {:.1} µs | {:.1} µs | {:.1}× |",
                cached / 1e3,
                recompute / 1e3,
                recompute / cached
            );
        }
    }
    println!(
        "| all 31 | {:.2} ms | {:.2} ms | {:.1}× |",
        cached_sum / 1e6,
        recompute_sum / 1e6,
        recompute_sum / cached_sum
    );

    // One weight pass for K sequences (`step_batch`, as batched look-ahead would decode the
    // candidates) against K passes of one sequence each (`step_block`, what guidance does
    // now): K copies of the cache at timestep 15, each decoding that tick's three tokens.
    let t = 15;
    prefix(&mut cache, t);
    let mut copy_bufs = vec![vec![0.0_f32; KvCache::required_len(&header)]; GUIDED_K];
    let mut copies: Vec<KvCache<'_>> = copy_bufs
        .iter_mut()
        .map(|b| KvCache::new(&header, b).unwrap())
        .collect();
    for copy in &mut copies {
        cache.copy_into(copy).unwrap();
    }
    let shared = cache.position();
    let tick: Vec<Token> = (0..GUIDED_K).flat_map(|_| tokens(t)).collect();
    let mut out = vec![Prediction::default(); tick.len()];
    let mut scratch = vec![0.0_f32; decoder.batch_scratch_len(tick.len())];
    let sync = |copies: &mut [KvCache<'_>]| {
        for copy in copies {
            cache.copy_newer_into(copy, shared).unwrap();
        }
    };
    let sync_only = median_ns(51, || sync(&mut copies));
    let blocks = median_ns(51, || {
        sync(&mut copies);
        for (copy, out) in copies.iter_mut().zip(out.chunks_exact_mut(3)) {
            decoder.step_block(copy, &tick[..3], out).unwrap();
        }
        black_box(&out);
    }) - sync_only;
    let batch = median_ns(51, || {
        sync(&mut copies);
        decoder
            .step_batch(&mut copies, &tick, &mut scratch, &mut out)
            .unwrap();
        black_box(&out);
    }) - sync_only;
    println!();
    println!(
        "K = {GUIDED_K} sequences at timestep {t}, a tick's three tokens each: {GUIDED_K} \
         passes (step_block) {:.1} µs, one batched pass (step_batch) {:.1} µs: {:.1} against \
         {:.1} µs a sequence, {:.2}× faster batched",
        blocks / 1e3,
        batch / 1e3,
        blocks / 1e3 / GUIDED_K as f64,
        batch / 1e3 / GUIDED_K as f64,
        blocks / batch
    );

    // The roofline: 30 ticks, each a block that reads the weights once.
    let tokens_per_rollout = 30 * 3 - 1; // a_29 is decoded only if a 31st tick came
    let passes_per_rollout = 30.0;
    let flops: f64 = (0..tokens_per_rollout).map(|p| flops_at(&header, p)).sum();
    let peak = peak_flops();
    let per_token = bytes_per_token(&Weights::parse(file.as_bytes()).unwrap());
    let (l3, dram) = (bandwidth(4 << 20), bandwidth(512 << 20));
    let native_s = native_rollout / 1e9;
    let streamed = per_token * passes_per_rollout;
    println!();
    println!(
        "compute: {:.1} MFLOP per rollout ({:.2} per token on average); this core's f32 peak in \
         this build {:.1} GFLOP/s, a floor of {:.2} ms; native ran at {:.1} GFLOP/s = {:.0} % of it",
        flops / 1e6,
        flops / 1e6 / tokens_per_rollout as f64,
        peak / 1e9,
        flops / peak * 1e3,
        flops / native_s / 1e9,
        flops / native_s / peak * 100.0
    );
    println!(
        "memory: each tick reads the {:.2} MB of weights once, {:.0} MB per rollout; this core reads \
         {:.1} GB/s from a 4 MiB buffer (L3) and {:.1} GB/s from 512 MiB (memory): floors of \
         {:.2} ms and {:.2} ms; native read {:.1} GB/s = {:.0} % of the L3 rate",
        per_token / 1e6,
        streamed / 1e6,
        l3 / 1e9,
        dram / 1e9,
        streamed / l3 * 1e3,
        streamed / dram * 1e3,
        streamed / native_s / 1e9,
        streamed / native_s / l3 * 100.0
    );
    let cache_bytes = KvCache::required_len(&header) * 4;
    println!(
        "native memory: weights {} B (flash), cache + scratch {} B = {:.1} KiB (RAM, one buffer \
         of KvCache::required_len = {} f32)",
        file.as_bytes().len(),
        cache_bytes,
        cache_bytes as f64 / 1024.0,
        KvCache::required_len(&header)
    );
    black_box(tract.backend().position());
}
