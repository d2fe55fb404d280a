//! DAgger: the expert labels the states the learner drives itself into.
//!
//! A round rolls the current policy out from fresh initial states through the true dynamics
//! ([`evaluate::roll_out`]), picks [`Dagger::labels`] steps `k` of each rollout, and asks the
//! expert from the middle ([`expert::continue_from`]) to finish the trajectory from the
//! learner's own prefix `s_0..=s_k`, `a_0..a_k` so that the whole of it satisfies the spec with
//! ρ(φ, 0) ≥ `expert.min_robustness`, the data's own margin, or, where the learner's prefix has
//! put that out of reach, with the recoveries' smaller `recovery.min_robustness` (measured:
//! labels at the smaller margin alone teach the learner to pass nearer the faces than the data
//! do, and cost satisfaction). Each answer is a record
//! whose steps t ≥ k are the expert's labels (its `mask`); the learner's own steps before k are
//! context, never imitated. A prefix from which the spec has become impossible (the learner
//! touched the obstacle, or can no longer reach a region in time) gives no label and is counted.
//!
//! The records of round `r` are written to `dagger-RRR.safetensors` in the run folder (format
//! `pastel-dataset/2`, readable by every tool that reads the dataset), so a resumed run trains
//! on exactly the data an uninterrupted one would. Every draw is a function of the run's seed
//! and the round; every solve stops on work limits (the node cap), so a round gives the same
//! records on any machine.

use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::data::dataset::{Dataset, Discards, Precision, Record, Summary};
use crate::data::expert::{self, Cost, Microlp};
use crate::data::scenario::{Region, Scenario};
use crate::learn::evaluate::{self, Options, Rollout, splitmix};
use crate::learn::model::Model;

/// Largest [`Dagger::rollouts`].
pub const MAX_ROLLOUTS: usize = 100_000;

/// When and how much DAgger a training run does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Dagger {
    /// Rounds (0: none).
    pub rounds: usize,
    /// The first round follows this epoch (1-based), the next ones every [`Dagger::every`]
    /// epochs after it. 1: the policy after one epoch already drives itself somewhere the
    /// expert data never go.
    pub start: usize,
    /// Epochs between rounds. 1.
    pub every: usize,
    /// Rollouts per spec in a round. 200: about the dataset's recoveries per spec for a
    /// tenth of the data, labelled in a few minutes on two cores.
    pub rollouts: usize,
    /// Labelled steps per rollout, distinct, uniform in 1..=H−1. 2.
    pub labels: usize,
}

impl Default for Dagger {
    fn default() -> Self {
        Dagger {
            rounds: 0,
            start: 1,
            every: 1,
            rollouts: 200,
            labels: 2,
        }
    }
}

impl Dagger {
    /// Checks each field's range.
    ///
    /// # Errors
    /// [`Error::Setting`] naming the field and its range.
    pub fn validate(&self) -> Result<(), Error> {
        for (name, v, min, max) in [
            ("rounds", self.rounds, 0, 1000),
            ("start", self.start, 1, 1_000_000),
            ("every", self.every, 1, 1_000_000),
            ("rollouts", self.rollouts, 1, MAX_ROLLOUTS),
            ("labels", self.labels, 1, 64),
        ] {
            if !(min..=max).contains(&v) {
                return Err(Error::setting_value(
                    format!("dagger.{name}"),
                    v,
                    format!("must be in {min}..={max}"),
                ));
            }
        }
        Ok(())
    }

    /// Whether round number `done` (0-based: the rounds already done) follows epoch `epoch`
    /// (1-based).
    pub fn due(&self, epoch: usize, done: usize) -> bool {
        done < self.rounds
            && epoch >= self.start
            && (epoch - self.start).is_multiple_of(self.every)
            && (epoch - self.start) / self.every == done
    }
}

/// What a round did, for the log.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Rollouts driven.
    pub rollouts: usize,
    /// Labels asked for (steps whose prefix lies inside the state bounds).
    pub asked: usize,
    /// Labelled records kept.
    pub kept: usize,
    /// Steps not asked: the prefix left the workspace or the speed limit (the expert's program
    /// cannot start there), or the policy gave a non-finite action.
    pub out_of_bounds: usize,
    /// Labels kept at the recoveries' margin because the expert's was out of reach.
    pub at_fallback: usize,
    /// Failed labels (at both margins), by reason.
    pub failed: Discards,
    /// The solver's work for all of them.
    pub cost: Cost,
}

/// Round `round` of a run seeded `seed`: rolls `model` out [`Dagger::rollouts`] times per spec
/// and returns the labelled records as a dataset of `scenario_text` (the run's data's scenario),
/// with what it did. Labelling runs on rayon's pool (all cores unless the caller installs
/// another).
///
/// # Errors
/// The errors of [`evaluate::roll_out`], those of [`expert::continue_from`] (the time cap's
/// safety net, solver faults) in an [`Error::In`] naming the round, rollout, step and margin,
/// and [`Error::Setting`] for settings out of range.
pub fn round(
    model: &Model,
    scenario_text: &str,
    spec_names: &[String],
    dagger: &Dagger,
    seed: u64,
    round: usize,
) -> Result<(Dataset, Stats), Error> {
    dagger.validate()?;
    let scenario = Scenario::from_toml(scenario_text)?;
    let solver = Microlp::from_scenario(&scenario)?;
    let stream = splitmix(splitmix(seed ^ 0xDA66_E500_0000_0000) ^ round as u64);
    let options = Options {
        n: dagger.rollouts,
        seed: stream,
        ..Options::default()
    };
    let mut rollouts = Vec::with_capacity(dagger.rollouts * spec_names.len());
    evaluate::roll_out(model, &scenario, spec_names, &options, |r| {
        rollouts.push(r);
        Ok(())
    })?;
    let h = scenario.dynamics.horizon as usize;
    let bounds = scenario.dynamics.channel_bounds();
    let inside = |s: &[f64; 4]| {
        s.iter()
            .zip(&bounds)
            .all(|(v, (lo, hi))| (*lo..=*hi).contains(v))
    };
    let mut stats = Stats {
        rollouts: rollouts.len(),
        ..Stats::default()
    };
    // The steps to label: distinct k in 1..=H−1 from the rollout's own stream, kept where the
    // prefix s_0..=s_k lies inside the state box (the program's bounds).
    let mut asks: Vec<(usize, usize)> = Vec::new();
    for (n, r) in rollouts.iter().enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(splitmix(stream ^ n as u64));
        let labels = dagger.labels.min(h.saturating_sub(1));
        let mut ks: Vec<usize> = sample(&mut rng, h.saturating_sub(1), labels)
            .into_iter()
            .map(|k| k + 1)
            .collect();
        ks.sort_unstable();
        let valid = if r.non_finite {
            0
        } else {
            r.states.iter().take_while(|s| inside(s)).count()
        };
        for k in ks {
            if k < valid {
                asks.push((n, k));
            } else {
                stats.out_of_bounds += 1;
            }
        }
    }
    stats.asked = asks.len();
    // The data's margin first; the recoveries' only where the first is out of reach.
    let (wanted, fallback) = (
        scenario.expert.min_robustness,
        scenario.recovery.min_robustness,
    );
    let margins: &[f64] = if fallback < wanted {
        &[wanted, fallback]
    } else {
        &[fallback]
    };
    let answers = asks
        .par_iter()
        .map(|&(n, k)| {
            let r: &Rollout = &rollouts[n];
            let mut cost = Cost::default();
            let mut answer = Err(expert::Failure::Infeasible);
            for (i, &margin) in margins.iter().enumerate() {
                answer = expert::continue_from(
                    &scenario,
                    &r.formula,
                    &r.states[..=k],
                    &r.actions[..k],
                    margin,
                    &solver,
                    &mut cost,
                )
                .map_err(|e| {
                    e.within(format!(
                        "DAgger round {round}, rollout {} of {}, step {k}, margin {margin}",
                        r.index, spec_names[r.spec]
                    ))
                })?;
                if answer.is_ok() {
                    return Ok((answer, cost, i > 0));
                }
            }
            Ok((answer, cost, false))
        })
        .collect::<Result<Vec<_>, Error>>()?;
    let mut records = Vec::with_capacity(answers.len());
    for (&(n, k), (answer, cost, at_fallback)) in asks.iter().zip(answers) {
        stats.cost += cost;
        stats.at_fallback += usize::from(at_fallback && answer.is_ok());
        let r = &rollouts[n];
        match answer {
            Ok(trajectory) => records.push(Record {
                spec: scenario
                    .task_names()
                    .iter()
                    .position(|name| *name == spec_names[r.spec])
                    .unwrap_or(r.spec),
                index: r.index,
                recovery: round + 1,
                perturbed: Some(k - 1),
                attempt: 0,
                // A family's boxes are in its text; a scenario's by region name.
                regions: match &r.text {
                    Some(_) => Vec::new(),
                    None => scenario
                        .regions
                        .keys()
                        .filter_map(|name| r.layout.get(name).cloned())
                        .collect::<Vec<Region>>(),
                },
                text: r.text.clone(),
                trajectory,
                cost,
            }),
            Err(failure) => stats.failed.count(&failure),
        }
    }
    stats.kept = records.len();
    let summary = Summary {
        recovery: stats.failed,
        recovery_cost: stats.cost,
        ..Summary::default()
    };
    let dataset = Dataset {
        records,
        specs: Vec::new(),
        formulas: Vec::new(),
        region_names: scenario.regions.keys().cloned().collect(),
        scenario: scenario_text.to_owned(),
        seed,
        layout: format!(
            "dagger round={round} rollouts={} labels={}",
            dagger.rollouts, dagger.labels
        ),
        precision: Precision::F32,
        recoveries: 0,
        summary,
    };
    Ok((dataset, stats))
}
