//! Training, top to bottom: settings, data, model, optimiser, one loop with an evaluation every
//! epoch (held-out loss and closed-loop satisfaction), a checkpoint per epoch, resume.
//!
//! A run lives in one folder:
//!
//! | path | what |
//! |---|---|
//! | `settings.json` | the [`Settings`] (a resumed run reads them back) |
//! | `log.csv` | one row per epoch: losses, learning rate, time, satisfaction and ρ per spec |
//! | `step-NNNNNNN/` | a checkpoint: `checkpoint.json`, `model.bpk`, `optim.bpk`, `scenario.toml` |
//! | `latest` | the name of the newest checkpoint |
//! | `best/` | the checkpoint (without optimiser) with the best mean closed-loop satisfaction |
//!
//! Every random choice is a function of the seed and the step: the held-out split (the seed),
//! the weights (the seed), each epoch's batch order (seed, epoch) and each step's dropout masks
//! (seed, step; burn's generator reseeded under [`rng_lock`]). A checkpoint holds the weights,
//! AdamW's moments and the position in the run, so a resumed run takes exactly the steps an
//! uninterrupted one would (the tests check the weights are bit-identical).

use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::data::dataset;
use crate::data::scenario::Scenario;
use crate::learn::batch::{self, Data};
use crate::learn::curves;
use crate::learn::dagger::{self, Dagger};
use crate::learn::evaluate::{self, Options, Report, splitmix};
use crate::learn::model::{Config, Input, Model, Normalization, rng_lock};

/// The checkpoint format this code writes and reads.
pub const FORMAT: &str = "pastel-checkpoint/1";

// ---------------------------------------------------------------------------------------------
// Settings.

/// Everything a run depends on, with the defaults and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Dataset files of one robot, read in order ([`batch::load`]: the first names the
    /// scenario; a later one may add specs of its own).
    pub data: Vec<PathBuf>,
    /// The model (PASTEL or PACT, and its size).
    pub model: Config,
    /// Seed of the split, the weights, the batch order and dropout.
    pub seed: u64,
    /// Epochs; the learning-rate schedule spans all of them. 200.
    pub epochs: usize,
    /// Trajectories per step. 64: the size the throughput figures are measured at.
    pub batch: usize,
    /// Peak learning rate. 5e-4: minGPT's range for a model of ~1 M parameters.
    pub lr: f64,
    /// The cosine decays to `lr · min_lr_fraction`. 0.1, as nanoGPT.
    pub min_lr_fraction: f64,
    /// Linear warm-up over this fraction of all steps (at least one step). 0.05.
    pub warmup_fraction: f64,
    /// AdamW's decoupled weight decay (applied to every trained tensor: burn's AdamW has no
    /// per-parameter exclusion; LayerNorm gains are pulled toward 0 by `lr · 0.01` a step, which
    /// their gradients undo). 0.01.
    pub weight_decay: f32,
    /// AdamW's β₂. 0.95: nanoGPT's for small batches (faster-adapting second moment).
    pub beta_2: f32,
    /// Global gradient-norm clipping (all tensors together, as PyTorch's `clip_grad_norm_`). 1.0.
    pub grad_clip: f32,
    /// Weight λ of the spec-relevance loss (PASTEL). 0.1: the term lies in [0, 2] while the
    /// prediction loss falls to ~0.1; a larger weight lets it dominate late training.
    pub spec_weight: f32,
    /// Fraction of trajectories held out, by trajectory. 0.1.
    pub heldout: f64,
    /// Closed-loop rollouts per spec after each evaluated epoch (0: none). 10: ~3 s here.
    pub eval_n: usize,
    /// Evaluate every this many epochs (the last epoch always). 1.
    pub eval_every: usize,
    /// Step checkpoints kept (older ones are deleted; `best/` is kept apart). 2.
    pub keep: usize,
    /// Train on the first N expert trajectories per spec of the data files (with their
    /// recoveries) only: a learning curve on one file. `None` (default): all of them.
    #[serde(default)]
    pub per_spec: Option<usize>,
    /// DAgger rounds between epochs ([`dagger`](crate::learn::dagger)); none by default.
    #[serde(default)]
    pub dagger: Dagger,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            data: Vec::new(),
            model: Config::default(),
            seed: 0,
            epochs: 200,
            batch: 64,
            lr: 5e-4,
            min_lr_fraction: 0.1,
            warmup_fraction: 0.05,
            weight_decay: 0.01,
            beta_2: 0.95,
            grad_clip: 1.0,
            spec_weight: 0.1,
            heldout: 0.1,
            eval_n: 10,
            eval_every: 1,
            keep: 2,
            per_spec: None,
            dagger: Dagger::default(),
        }
    }
}

impl Settings {
    /// Checks each field's range.
    ///
    /// # Errors
    /// [`Error::Setting`] naming the field and its range.
    pub fn validate(&self) -> Result<(), Error> {
        self.model.validate()?;
        self.dagger.validate()?;
        let bad =
            |name: &str, value: String, rule: String| Err(Error::setting_value(name, value, rule));
        if self.data.is_empty() {
            return Err(Error::setting("data", "give at least one dataset file"));
        }
        for (name, v, max) in [
            ("epochs", self.epochs, 1_000_000),
            ("batch", self.batch, 65_536),
            ("eval_every", self.eval_every, 1_000_000),
            ("keep", self.keep, 1_000_000),
        ] {
            if !(1..=max).contains(&v) {
                return bad(name, v.to_string(), format!("must be in 1..={max}"));
            }
        }
        if self.per_spec == Some(0) {
            return bad(
                "per_spec",
                "0".into(),
                "keep at least one trajectory per spec".into(),
            );
        }
        if self.eval_n > evaluate::MAX_ROLLOUTS {
            return bad(
                "eval_n",
                self.eval_n.to_string(),
                format!("must be in 0..={}", evaluate::MAX_ROLLOUTS),
            );
        }
        let unit = |name: &str, v: f64| -> Result<(), Error> {
            if v.is_finite() && (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(Error::setting_value(
                    name,
                    format!("{v:?}"),
                    "must be in [0, 1]",
                ))
            }
        };
        unit("min_lr_fraction", self.min_lr_fraction)?;
        unit("warmup_fraction", self.warmup_fraction)?;
        unit("heldout", self.heldout)?;
        unit("beta_2", f64::from(self.beta_2))?;
        for (name, v) in [
            ("lr", self.lr),
            ("weight_decay", f64::from(self.weight_decay)),
            ("grad_clip", f64::from(self.grad_clip)),
            ("spec_weight", f64::from(self.spec_weight)),
        ] {
            if !(v.is_finite() && (0.0..=1e3).contains(&v)) {
                return bad(
                    name,
                    format!("{v:?}"),
                    "must be finite, in [0, 1000]".into(),
                );
            }
        }
        Ok(())
    }

    /// The learning rate at step `step` of `total`: linear warm-up, then cosine decay. The
    /// step may be fractional: a run whose epochs grow (DAgger adds data) counts its place
    /// as epochs done plus the fraction of this one, times the steps per epoch of its first.
    pub fn learning_rate(&self, step: f64, total: f64) -> f64 {
        let warmup = (self.warmup_fraction * total).ceil().max(1.0);
        if step < warmup {
            return self.lr * (step + 1.0).min(warmup) / warmup;
        }
        let span = (total - warmup).max(1.0);
        let progress = ((step - warmup) / span).min(1.0);
        let min = self.lr * self.min_lr_fraction;
        min + (self.lr - min) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
    }
}

/// Where a run stands, saved in every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    /// [`FORMAT`].
    pub format: String,
    /// [`pastel_stl::tokens::VERSION`] of the spec tokens the model was trained on.
    pub token_version: u16,
    /// The model's configuration.
    pub model: Config,
    /// The dataset's normalisation (the weights hold it too; here for people and other tools).
    pub normalization: Normalization,
    /// Spec names, in the dataset's order.
    pub spec_names: Vec<String>,
    /// The epoch in progress (0-based).
    pub epoch: usize,
    /// Batches of that epoch done.
    pub batch_in_epoch: usize,
    /// Optimiser steps done.
    pub step: u64,
    /// Seconds spent training so far (all sessions).
    pub seconds: f64,
    /// Best (mean closed-loop satisfaction, mean ρ) so far, compared in that order.
    pub best: Option<[f64; 2]>,
    /// DAgger rounds done (their records are `dagger-RRR.safetensors` in the run folder).
    #[serde(default)]
    pub dagger_rounds: usize,
}

/// What [`run`] did.
#[derive(Clone, Debug)]
pub struct Summary {
    /// Where the run stands now.
    pub meta: Meta,
    /// Whether every epoch is done (else the budget stopped it).
    pub finished: bool,
    /// Steps taken in this session and the seconds they took.
    pub session_steps: u64,
    /// Seconds of this session's optimiser steps (data, forward, backward, update).
    pub session_step_seconds: f64,
    /// The last closed-loop evaluation.
    pub report: Option<Report>,
}

/// How one session runs (not saved: a resumed run may choose differently).
#[derive(Clone, Debug, Default)]
pub struct Session {
    /// Continue the run in `out` (settings from `out/settings.json`).
    pub resume: bool,
    /// Stop after this many minutes of this session (at the next step; a checkpoint is written).
    pub minutes: Option<f64>,
    /// Stop after this many steps of this session (tests: an interruption at a given step).
    pub max_steps: Option<u64>,
    /// Draw a progress bar on stderr.
    pub progress: bool,
}

// ---------------------------------------------------------------------------------------------
// The run.

/// Trains as `settings` say into `out`, or resumes the run there.
///
/// # Errors
/// [`Error::Setting`] for settings out of range or an `out` that holds another run (without
/// `resume`); [`Error::File`] for a resumed run whose checkpoint disagrees with its settings;
/// [`Error::Io`] and [`Error::Write`] for file trouble; [`Error::NonFiniteLoss`] or
/// [`Error::NonFiniteGradient`] for a loss or gradient that is not finite; [`Error::Record`]
/// for a checkpoint that does not load or save; the errors of [`batch::load`] and
/// [`evaluate::evaluate`].
pub fn run(settings: &Settings, out: &Path, session: &Session) -> Result<Summary, Error> {
    let started = Instant::now();
    // Settings: this run's, or the saved ones.
    let settings_path = out.join("settings.json");
    let settings = if session.resume {
        read_json::<Settings>(&settings_path)?
    } else if settings_path.exists() {
        return Err(Error::setting_value(
            "out",
            out.display(),
            "holds a run already; pass --resume to continue it or choose another --out",
        ));
    } else {
        settings.clone()
    };
    settings.validate()?;
    fs::create_dir_all(out).map_err(io(out))?;
    write_atomic(&settings_path, &json(&settings)?)?;

    // Data, split by trajectory; DAgger's records (all for training) after the files'.
    let mut data = with_dagger(&settings, out, 0)?;
    let scenario = Scenario::from_toml(&data.scenario_text)?;
    // Evaluated: the specs trained on that the first file's scenario holds, then any task
    // family held out of the data (logged beside them, never used to pick the best checkpoint).
    let own_names = scenario.own_names(&data.spec_names);
    let evaluated_names = scenario.with_held_out(&data.spec_names);
    let base = data.examples.len();
    let (mut train, heldout) = batch::split(base, settings.heldout, settings.seed);
    if train.is_empty() {
        return Err(Error::setting(
            "data",
            "no trajectory left to train on once heldout's share is set aside",
        ));
    }
    // The schedule is laid out in the first epoch's steps; later epochs may be longer.
    let steps_per_epoch = train.len().div_ceil(settings.batch);
    let total_steps = (settings.epochs * steps_per_epoch) as u64;

    // Model and optimiser: fresh, or from the latest checkpoint.
    let device = Device::flex().autodiff();
    let latest = if session.resume {
        latest_checkpoint(out)?
    } else {
        None
    };
    let (mut model, mut optim, mut meta) = match latest {
        Some(dir) => {
            let (model, meta) = load_model(&dir, &device)?;
            if meta.model != settings.model || meta.spec_names != data.spec_names {
                return Err(Error::file(
                    &dir,
                    format!("its model or specs differ from {}", settings_path.display()),
                ));
            }
            let path = dir.join("optim.bpk");
            let optim = optimizer(&settings)
                .load(&path)
                .map_err(|source| Error::Record { path, source })?;
            (model, optim, meta)
        }
        None => {
            let norm = normalization(&data, &train)?;
            let model = Model::new(&settings.model, &norm, settings.seed, &device)?;
            let meta = Meta {
                format: FORMAT.into(),
                token_version: pastel_stl::tokens::VERSION,
                model: settings.model.clone(),
                normalization: norm,
                spec_names: data.spec_names.clone(),
                epoch: 0,
                batch_in_epoch: 0,
                step: 0,
                seconds: 0.0,
                best: None,
                dagger_rounds: 0,
            };
            (model, optimizer(&settings), meta)
        }
    };
    if meta.dagger_rounds > 0 {
        data = with_dagger(&settings, out, meta.dagger_rounds)?;
        train.extend(base..data.examples.len());
    }
    let log_path = out.join("log.csv");
    if !log_path.exists() {
        write_atomic(&log_path, &log_header(&evaluated_names))?;
    }

    // The loop.
    let bar = if session.progress {
        ProgressBar::new(total_steps).with_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] step {pos}/{len} epoch {msg}, eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    } else {
        ProgressBar::hidden()
    };
    bar.set_position(meta.step);
    let (mut session_steps, mut step_seconds) = (0_u64, 0.0_f64);
    let (mut epoch_loss, mut epoch_spec, mut epoch_batches) = (0.0_f64, 0.0_f64, 0_usize);
    let mut report = None;
    let budget_hit = |steps: u64| {
        session
            .minutes
            .is_some_and(|m| started.elapsed().as_secs_f64() >= m * 60.0)
            || session.max_steps.is_some_and(|m| steps >= m)
    };
    while meta.epoch < settings.epochs {
        let order = epoch_order(&train, settings.seed, meta.epoch);
        let batches: Vec<&[usize]> = order.chunks(settings.batch).collect();
        while meta.batch_in_epoch < batches.len() {
            if budget_hit(session_steps) {
                meta.seconds += started.elapsed().as_secs_f64();
                save(out, &settings, &data, &model, &optim, &meta)?;
                bar.abandon();
                return Ok(Summary {
                    meta,
                    finished: false,
                    session_steps,
                    session_step_seconds: step_seconds,
                    report,
                });
            }
            bar.set_message(format!("{}/{}", meta.epoch + 1, settings.epochs));
            let t0 = Instant::now();
            let place = meta.epoch as f64 + meta.batch_in_epoch as f64 / batches.len() as f64;
            let lr = settings.learning_rate(place * steps_per_epoch as f64, total_steps as f64);
            let (input, mask) = batch::batch(&data, batches[meta.batch_in_epoch], &device)?;
            let (m, loss) = step(model, &mut optim, &input, &mask, &settings, lr, meta.step)?;
            model = m;
            step_seconds += t0.elapsed().as_secs_f64();
            (epoch_loss, epoch_spec, epoch_batches) = (
                epoch_loss + loss.total,
                epoch_spec + loss.spec,
                epoch_batches + 1,
            );
            meta.step += 1;
            meta.batch_in_epoch += 1;
            session_steps += 1;
            bar.set_position(meta.step);
        }
        // End of the epoch: held-out loss, closed-loop satisfaction, checkpoint, log.
        let last = meta.epoch + 1 == settings.epochs;
        let evaluated =
            settings.eval_n > 0 && ((meta.epoch + 1) % settings.eval_every == 0 || last);
        let (held_loss, held_spec) = heldout_loss(&model, &data, &heldout, &settings)?;
        report = if evaluated {
            let options = Options {
                n: settings.eval_n,
                seed: settings.seed ^ 0xE7A1_5EED,
                ..Options::default()
            };
            Some(evaluate::evaluate(
                &model,
                &scenario,
                &evaluated_names,
                &options,
            )?)
        } else {
            None
        };
        let elapsed = meta.seconds + started.elapsed().as_secs_f64();
        let epoch = meta.epoch + 1;
        meta.epoch += 1;
        meta.batch_in_epoch = 0;
        // The best checkpoint is chosen on the specs trained on, never on a held-out family.
        let better = report
            .as_ref()
            .map(|r| r.first(own_names.len()))
            .map(|r| [r.mean_satisfaction(), r.mean_robustness()])
            .filter(|s| {
                meta.best
                    .is_none_or(|b| s[0] > b[0] || (s[0] == b[0] && s[1] > b[1]))
            });
        if let Some(score) = better {
            meta.best = Some(score);
        }
        let mut saved = meta.clone();
        saved.seconds = elapsed;
        let dir = save(out, &settings, &data, &model, &optim, &saved)?;
        if better.is_some() {
            save_best(out, &dir)?;
        }
        let batches_seen = epoch_batches.max(1) as f64;
        append_log(
            &log_path,
            &LogRow {
                epoch,
                step: meta.step,
                lr: settings
                    .learning_rate((epoch * steps_per_epoch) as f64 - 1.0, total_steps as f64),
                train_loss: (epoch_batches > 0).then_some(epoch_loss / batches_seen),
                train_spec: (epoch_batches > 0).then_some(epoch_spec / batches_seen),
                heldout_loss: held_loss,
                heldout_spec: held_spec,
                seconds: elapsed,
                report: report.as_ref(),
                trained: own_names.len(),
            },
        )?;
        if evaluated {
            let held_out = &evaluated_names[own_names.len()..];
            let title = format!(
                "{} {}, closed-loop satisfaction per epoch",
                if settings.model.spec {
                    "PASTEL"
                } else {
                    "PACT"
                },
                out.display()
            );
            curves::write(out, held_out, &title)?;
        }
        say(
            &bar,
            format!(
                "epoch {epoch}: train {:.4}, held-out {}{}",
                epoch_loss / batches_seen,
                held_loss.map_or("-".into(), |l| format!("{l:.4}")),
                report.as_ref().map_or(String::new(), |r| format!(
                    ", satisfied {}",
                    r.specs
                        .iter()
                        .map(|s| format!("{} {:.0}%", s.name, 100.0 * s.satisfaction()))
                        .collect::<Vec<_>>()
                        .join(" ")
                ))
            ),
        );
        (epoch_loss, epoch_spec, epoch_batches) = (0.0, 0.0, 0);
        if settings.dagger.due(epoch, meta.dagger_rounds) {
            let round = meta.dagger_rounds;
            say(
                &bar,
                format!("DAgger round {}: rolling out and labelling", round + 1),
            );
            let (labels, stats) = dagger::round(
                &model.valid(),
                &data.scenario_text,
                &own_names,
                &settings.dagger,
                settings.seed,
                round,
            )?;
            dataset::write(&dagger_path(out, round), &labels)?;
            say(
                &bar,
                format!(
                    "DAgger round {}: {} rollouts, {} labels asked, {} kept ({} of them at the \
                 recoveries' margin; {} infeasible, {} capped, {} rejected, {} outside the \
                 bounds), {} solver nodes",
                    round + 1,
                    stats.rollouts,
                    stats.asked,
                    stats.kept,
                    stats.at_fallback,
                    stats.failed.infeasible,
                    stats.failed.capped,
                    stats.failed.rejected,
                    stats.out_of_bounds,
                    stats.cost.nodes
                ),
            );
            meta.dagger_rounds += 1;
            let mut saved = meta.clone();
            saved.seconds = meta.seconds + started.elapsed().as_secs_f64();
            save(out, &settings, &data, &model, &optim, &saved)?;
            let old = data.examples.len();
            data = with_dagger(&settings, out, meta.dagger_rounds)?;
            train.extend(old..data.examples.len());
        }
    }
    bar.finish();
    meta.seconds += started.elapsed().as_secs_f64();
    Ok(Summary {
        meta,
        finished: true,
        session_steps,
        session_step_seconds: step_seconds,
        report,
    })
}

/// A line above the progress bar, or on stderr when there is no bar (a log file, a pipe: the
/// bar is hidden there and would swallow the line).
fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// The file of DAgger round `round` (0-based) in run folder `out`.
pub fn dagger_path(out: &Path, round: usize) -> PathBuf {
    out.join(format!("dagger-{round:03}.safetensors"))
}

/// The run's data: its files (the first `per_spec` trajectories per spec, if set), then the
/// records of its first `rounds` DAgger rounds.
fn with_dagger(settings: &Settings, out: &Path, rounds: usize) -> Result<Data, Error> {
    let mut paths = settings.data.clone();
    paths.extend((0..rounds).map(|r| dagger_path(out, r)));
    let files = settings.data.len();
    batch::load_where(&paths, |file, record| {
        file >= files || settings.per_spec.is_none_or(|n| record.index < n)
    })
}

/// AdamW as `settings` say (ε = 1e-8, PyTorch's; burn's default is 1e-5).
pub fn optimizer(settings: &Settings) -> ModuleOptimizer {
    AdamWConfig::new()
        .with_beta_2(settings.beta_2)
        .with_epsilon(1e-8)
        .with_weight_decay(settings.weight_decay)
        .init()
}

/// The losses of one step, read back from the device.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepLoss {
    /// The minimised total.
    pub total: f64,
    /// The spec-relevance part (before its weight).
    pub spec: f64,
    /// The gradient's global norm before clipping.
    pub grad_norm: f64,
}

/// One optimiser step on a batch: forward (dropout drawn from `(settings.seed, step)`),
/// backward, global-norm clipping, AdamW at learning rate `lr`. Returns the updated model.
///
/// # Errors
/// [`Error::NonFiniteLoss`] or [`Error::NonFiniteGradient`] if the loss or the gradient norm
/// is not finite (the model is dropped: go back to the last checkpoint), [`Error::TensorRead`]
/// if they cannot be read, and the errors of [`Model::loss`].
#[allow(clippy::too_many_arguments)]
pub fn step(
    model: Model,
    optim: &mut ModuleOptimizer,
    input: &Input,
    mask: &Tensor<2>,
    settings: &Settings,
    lr: f64,
    step: u64,
) -> Result<(Model, StepLoss), Error> {
    let device = model.device();
    let (loss, grads) = {
        // Dropout masks of step `step` come from (seed, step) whatever ran before.
        let _rng = rng_lock();
        device.seed(step_seed(settings.seed, step));
        let loss = model.loss(input, mask, settings.spec_weight)?;
        let grads = loss.total.backward();
        (loss, grads)
    };
    let total = scalar(loss.total)?;
    let spec = scalar(loss.spec)?;
    if !total.is_finite() {
        return Err(Error::NonFiniteLoss { step, loss: total });
    }
    let mut grads = GradientsParams::from_grads(grads, &model);
    let grad_norm = clip_global_norm(&model, &mut grads, settings.grad_clip)?;
    if !grad_norm.is_finite() {
        return Err(Error::NonFiniteGradient {
            step,
            norm: grad_norm,
        });
    }
    let model = optim.step(lr, model, grads);
    Ok((
        model,
        StepLoss {
            total,
            spec,
            grad_norm,
        },
    ))
}

/// Scales every gradient by `min(1, max_norm / ‖g‖)`, `‖g‖` over all tensors together; returns
/// `‖g‖` (leaving the gradients as they are when it is not finite: the caller refuses it).
///
/// # Errors
/// [`Error::TensorRead`] if the norm cannot be read.
fn clip_global_norm(
    model: &Model,
    grads: &mut GradientsParams,
    max_norm: f32,
) -> Result<f64, Error> {
    struct SumSquares<'a> {
        grads: &'a GradientsParams,
        sum: Option<Tensor<1>>,
    }
    impl ModuleVisitor for SumSquares<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                let s = g.powf_scalar(2.0).sum();
                self.sum = Some(match self.sum.take() {
                    Some(acc) => acc + s,
                    None => s,
                });
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: f32,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads
                    .register::<D>(param.id, g.mul_scalar(self.factor));
            }
        }
    }
    let mut sum = SumSquares { grads, sum: None };
    model.visit(&mut sum);
    let Some(sum) = sum.sum else {
        return Ok(0.0);
    };
    let norm = scalar(sum)?.sqrt();
    if !norm.is_finite() {
        // The caller says so, with the step.
        return Ok(norm);
    }
    if norm > f64::from(max_norm) {
        model.visit(&mut Scale {
            grads,
            factor: (f64::from(max_norm) / (norm + 1e-6)) as f32,
        });
    }
    Ok(norm)
}

/// The held-out loss (total, spec part), without dropout; `None` without held-out trajectories.
fn heldout_loss(
    model: &Model,
    data: &Data,
    heldout: &[usize],
    settings: &Settings,
) -> Result<(Option<f64>, Option<f64>), Error> {
    if heldout.is_empty() {
        return Ok((None, None));
    }
    let model = model.valid();
    let device = model.device();
    let (mut total, mut spec, mut weight) = (0.0, 0.0, 0.0);
    for chunk in heldout.chunks(settings.batch) {
        let (input, mask) = batch::batch(data, chunk, &device)?;
        let loss = model.loss(&input, &mask, settings.spec_weight)?;
        let w = chunk.len() as f64;
        total += w * scalar(loss.total)?;
        spec += w * scalar(loss.spec)?;
        weight += w;
    }
    Ok((Some(total / weight), Some(spec / weight)))
}

/// The training split's normalisation (masked steps left out).
fn normalization(data: &Data, train: &[usize]) -> Result<Normalization, Error> {
    let (mut states, mut actions, mut weights) = (Vec::new(), Vec::new(), Vec::new());
    for &i in train {
        let e = &data.examples[i];
        // The last action moves nothing (zero in the data): leave it out of the statistics.
        let n = e.states.len().saturating_sub(1);
        states.extend_from_slice(&e.states[..n]);
        actions.extend_from_slice(&e.actions[..n]);
        weights.extend(e.mask[..n].iter().map(|w| w.max(1e-6)));
    }
    Normalization::fit(&states, &actions, &weights)
}

/// Epoch `epoch`'s order of the training trajectories.
fn epoch_order(train: &[usize], seed: u64, epoch: usize) -> Vec<usize> {
    let mut order = train.to_vec();
    let stream = splitmix(splitmix(seed ^ 0x0BA7_C400_0000_0000) ^ epoch as u64);
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(stream));
    order
}

/// The dropout seed of step `step`.
fn step_seed(seed: u64, step: u64) -> u64 {
    splitmix(splitmix(seed ^ 0xD50F_0000_0000_0000) ^ step)
}

fn scalar(t: Tensor<1>) -> Result<f64, Error> {
    t.try_into_scalar::<f32>()
        .map(f64::from)
        .map_err(|source| Error::TensorRead {
            what: "a scalar".into(),
            source,
        })
}

// ---------------------------------------------------------------------------------------------
// Checkpoints.

/// Writes a checkpoint `out/step-NNNNNNN/`, points `latest` at it and deletes checkpoints past
/// `settings.keep`. Returns its folder.
fn save(
    out: &Path,
    settings: &Settings,
    data: &Data,
    model: &Model,
    optim: &ModuleOptimizer,
    meta: &Meta,
) -> Result<PathBuf, Error> {
    let name = format!("step-{:07}", meta.step);
    let dir = out.join(&name);
    let partial = out.join(format!("{name}.partial"));
    if partial.exists() {
        fs::remove_dir_all(&partial).map_err(io(&partial))?;
    }
    fs::create_dir_all(&partial).map_err(io(&partial))?;
    let record = |path: PathBuf| move |source| Error::Record { path, source };
    let model_path = partial.join("model.bpk");
    model
        .clone()
        .save_file(&model_path)
        .map_err(record(model_path))?;
    let optim_path = partial.join("optim.bpk");
    optim.save(&optim_path).map_err(record(optim_path))?;
    write_atomic(&partial.join("checkpoint.json"), &json(meta)?)?;
    write_atomic(&partial.join("scenario.toml"), &data.scenario_text)?;
    if dir.exists() {
        fs::remove_dir_all(&dir).map_err(io(&dir))?;
    }
    fs::rename(&partial, &dir).map_err(io(&dir))?;
    write_atomic(&out.join("latest"), &name)?;
    // Keep the newest `keep` checkpoints.
    let mut steps: Vec<String> = fs::read_dir(out)
        .map_err(io(out))?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("step-") && !n.ends_with(".partial"))
        .collect();
    steps.sort();
    let old = steps.len().saturating_sub(settings.keep);
    for stale in &steps[..old] {
        let path = out.join(stale);
        fs::remove_dir_all(&path).map_err(io(&path))?;
    }
    Ok(dir)
}

/// Copies checkpoint `dir` (without the optimiser) to `out/best/`.
fn save_best(out: &Path, dir: &Path) -> Result<(), Error> {
    let best = out.join("best");
    let partial = out.join("best.partial");
    for path in [&partial] {
        if path.exists() {
            fs::remove_dir_all(path).map_err(io(path))?;
        }
    }
    fs::create_dir_all(&partial).map_err(io(&partial))?;
    for file in ["model.bpk", "checkpoint.json", "scenario.toml"] {
        fs::copy(dir.join(file), partial.join(file)).map_err(io(&dir.join(file)))?;
    }
    if best.exists() {
        fs::remove_dir_all(&best).map_err(io(&best))?;
    }
    fs::rename(&partial, &best).map_err(io(&best))
}

/// The checkpoint `out/latest` names, if any.
fn latest_checkpoint(out: &Path) -> Result<Option<PathBuf>, Error> {
    let latest = out.join("latest");
    if !latest.exists() {
        return Ok(None);
    }
    let name = fs::read_to_string(&latest).map_err(io(&latest))?;
    let name = name.trim();
    if !(name.starts_with("step-") && name[5..].bytes().all(|b| b.is_ascii_digit())) {
        return Err(Error::file(
            &latest,
            format!("names {name:?}, not a checkpoint folder"),
        ));
    }
    Ok(Some(out.join(name)))
}

/// Resolves `path` to a checkpoint folder: itself if it holds `checkpoint.json`, else the one a
/// run folder's `latest` names.
///
/// # Errors
/// [`Error::File`] if it is neither.
pub fn checkpoint_dir(path: &Path) -> Result<PathBuf, Error> {
    if path.join("checkpoint.json").is_file() {
        return Ok(path.to_owned());
    }
    latest_checkpoint(path)?.ok_or_else(|| {
        Error::file(
            path,
            "neither a checkpoint (checkpoint.json) nor a run folder (latest)",
        )
    })
}

/// Loads the model of checkpoint folder `dir` onto `device`.
///
/// # Errors
/// [`Error::Io`], [`Error::Json`], [`Error::File`] for a checkpoint of another format or token
/// version, [`Error::Record`] for weights that do not load or match the configuration.
pub fn load_model(dir: &Path, device: &Device) -> Result<(Model, Meta), Error> {
    let meta: Meta = read_json(&dir.join("checkpoint.json"))?;
    if meta.format != FORMAT || meta.token_version != pastel_stl::tokens::VERSION {
        return Err(Error::file(
            dir,
            format!(
                "format {:?}, token version {}; this build reads {FORMAT:?}, version {}",
                meta.format,
                meta.token_version,
                pastel_stl::tokens::VERSION
            ),
        ));
    }
    let fresh = Model::new(&meta.model, &meta.normalization, 0, device)?;
    let path = dir.join("model.bpk");
    let record = match ModuleRecord::load(&path) {
        Ok(record) => record,
        Err(source) => return Err(Error::Record { path, source }),
    };
    let model = match fresh.try_load_record(record) {
        Ok(model) => model,
        Err(source) => return Err(Error::Record { path, source }),
    };
    Ok((model, meta))
}

/// Loads a checkpoint (folder or run folder, as [`checkpoint_dir`]) with its scenario.
///
/// # Errors
/// As [`checkpoint_dir`], [`load_model`] and [`Scenario::from_toml`].
pub fn load_checkpoint(path: &Path, device: &Device) -> Result<(Model, Meta, Scenario), Error> {
    let dir = checkpoint_dir(path)?;
    let (model, meta) = load_model(&dir, device)?;
    let scenario = Scenario::load(&dir.join("scenario.toml"))?;
    Ok((model, meta, scenario))
}

// ---------------------------------------------------------------------------------------------
// The log and small file helpers.

struct LogRow<'a> {
    epoch: usize,
    step: u64,
    lr: f64,
    train_loss: Option<f64>,
    train_spec: Option<f64>,
    heldout_loss: Option<f64>,
    heldout_spec: Option<f64>,
    seconds: f64,
    report: Option<&'a Report>,
    /// The report's first `trained` specs are trained on; `sat_mean` is theirs.
    trained: usize,
}

fn log_header(spec_names: &[String]) -> String {
    let mut header =
        "epoch,step,lr,train_loss,train_spec_loss,heldout_loss,heldout_spec_loss,seconds"
            .to_owned();
    for name in spec_names {
        header.push_str(&format!(",sat_{name},rho_{name},obstacle_{name}"));
    }
    header.push_str(",sat_mean\n");
    header
}

fn append_log(path: &Path, row: &LogRow) -> Result<(), Error> {
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
    let mut line = format!(
        "{},{},{:.3e},{},{},{},{},{:.1}",
        row.epoch,
        row.step,
        row.lr,
        opt(row.train_loss),
        opt(row.train_spec),
        opt(row.heldout_loss),
        opt(row.heldout_spec),
        row.seconds
    );
    match row.report {
        Some(r) => {
            for s in &r.specs {
                line.push_str(&format!(
                    ",{:.4},{:.4},{}",
                    s.satisfaction(),
                    s.mean_robustness,
                    s.invariant_violations
                ));
            }
            line.push_str(&format!(",{:.4}", r.first(row.trained).mean_satisfaction()));
        }
        None => {
            let header = fs::read_to_string(path).map_err(io(path))?;
            let columns = header.lines().next().map_or(0, |h| h.split(',').count());
            line.push_str(&",".repeat(columns.saturating_sub(8)));
        }
    }
    line.push('\n');
    let mut file = fs::OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(io(path))?;
    file.write_all(line.as_bytes()).map_err(io(path))
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_owned(),
        source,
    }
}

fn json<T: Serialize>(value: &T) -> Result<String, Error> {
    serde_json::to_string_pretty(value).map_err(|source| Error::Json { path: None, source })
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, Error> {
    let text = fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|source| Error::Json {
        path: Some(path.to_owned()),
        source,
    })
}

/// Writes `text` to `path` through a temporary file and a rename.
fn write_atomic(path: &Path, text: &str) -> Result<(), Error> {
    let partial = path.with_extension("partial");
    fs::write(&partial, text).map_err(io(&partial))?;
    fs::rename(&partial, path).map_err(io(path))
}
