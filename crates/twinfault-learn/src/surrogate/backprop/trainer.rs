//! The kernel trainer's state and its per-group step, its rows split over threads.

use super::{Adam, ChunkLoss, Memory, OutputConsts, Tape, Weights, backward, forward};
use crate::surrogate::config::SurrogateConfig;
use crate::surrogate::data::{Normalization, Prepared, WindowBatch};
use crate::surrogate::model::SurrogateNet;
use crate::surrogate::training::{chunks, group_steps, shares};

/// `work` on every job, the first on this thread and each other one on its own; the results in
/// the jobs' order.
fn on_threads<J: Send, R: Send>(jobs: Vec<J>, work: &(impl Fn(J) -> R + Sync)) -> Vec<R> {
    std::thread::scope(|s| {
        let mut jobs = jobs.into_iter();
        let Some(mine) = jobs.next() else {
            return Vec::new();
        };
        let handles: Vec<_> = jobs.map(|job| s.spawn(move || work(job))).collect();
        let mut out = vec![work(mine)];
        out.extend(
            handles
                .into_iter()
                .map(|h| h.join().expect("a training thread panicked")),
        );
        out
    })
}

/// The state of a kernel-trained surrogate: its weights, optimizer, and each training thread's
/// tape and gradient buffers.
#[derive(Debug, Clone)]
pub(crate) struct KernelTrainer {
    pub weights: Weights,
    adam: Adam,
    out: OutputConsts,
    tapes: Vec<Tape>,
    grads: Vec<Weights>,
}

impl KernelTrainer {
    /// Starts from `net`'s weights.
    pub fn new(net: &SurrogateNet, norm: &Normalization, config: &SurrogateConfig) -> Self {
        let weights = Weights::from_net(net);
        let clip = (config.grad_clip > 0.0).then_some(config.grad_clip as f32);
        let threads = config.train_threads.max(1);
        Self {
            adam: Adam::new(&weights, clip),
            out: OutputConsts::new(norm, config.output),
            tapes: vec![Tape::default(); threads],
            grads: vec![weights.zeros_like(); threads],
            weights,
        }
    }

    /// One group of trajectories through every chunk, one Adam step per chunk, its rows split
    /// over `config.train_threads` shares as burn's training splits them. Returns the sums of
    /// the one-step and rollout losses weighted by rows x steps, and that weight.
    #[allow(clippy::too_many_arguments)]
    pub fn train_group(
        &mut self,
        prepared: &[Prepared],
        group: &[usize],
        first: usize,
        learning_rate: f64,
        config: &SurrogateConfig,
        n: usize,
        m: usize,
    ) -> (f64, f64, f64) {
        let steps = group_steps(prepared, group);
        let parts = shares(group, config.train_threads.max(1));
        let mut carries: Vec<Option<Memory>> = vec![None; parts.len()];
        let mut each: Vec<_> = parts
            .iter()
            .map(|p| chunks(prepared, p, steps, config.rollout_steps, first, n, m))
            .collect();
        let (mut sum1, mut sum_r, mut weight) = (0.0, 0.0, 0.0);
        while let Some(batches) = each
            .iter_mut()
            .map(Iterator::next)
            .collect::<Option<Vec<_>>>()
        {
            let (w, out) = (&self.weights, &self.out);
            type Job<'j> = (
                (&'j (usize, usize, WindowBatch), &'j mut Option<Memory>),
                (&'j mut Tape, &'j mut Weights),
            );
            let work = |(((k0, _, batch), carry), (tape, grads)): Job<'_>| {
                let memory = if *k0 == 1 { None } else { carry.take() };
                let (loss, carried) = forward(w, out, batch, memory.as_ref(), tape);
                *carry = Some(carried);
                grads.tensors_mut().into_iter().for_each(|t| t.fill(0.0));
                let scale = batch.batch as f64 / group.len() as f64;
                backward(w, out, batch, tape, config.rollout_weight, scale, grads);
                loss
            };
            let jobs: Vec<_> = batches
                .iter()
                .zip(carries.iter_mut())
                .zip(self.tapes.iter_mut().zip(self.grads.iter_mut()))
                .collect();
            let losses: Vec<ChunkLoss> = on_threads(jobs, &work);
            for ((_, len, batch), loss) in batches.iter().zip(&losses) {
                let wgt = (len * batch.batch) as f64;
                sum1 += wgt * loss.one_step;
                sum_r += wgt * loss.rollout;
                weight += wgt;
            }
            let (total, rest) = self.grads[..batches.len()]
                .split_first_mut()
                .expect("at least one share");
            for g in rest.iter() {
                total.add(g);
            }
            self.adam.step(learning_rate, &mut self.weights, total);
        }
        (sum1, sum_r, weight)
    }

    /// Mean one-step and rollout losses over whole trajectories, forward only, as burn's
    /// validation runs them (groups of 256, chunks of full length), each group's rows split
    /// over the training threads.
    pub fn evaluate(
        &mut self,
        prepared: &[Prepared],
        config: &SurrogateConfig,
        n: usize,
        m: usize,
    ) -> (f64, f64) {
        let (w, out) = (&self.weights, &self.out);
        let (mut s1, mut sr, mut count) = (0.0, 0.0, 0.0);
        let all: Vec<usize> = (0..prepared.len()).collect();
        for group in all.chunks(256) {
            let steps = group_steps(prepared, group);
            let parts = shares(group, config.train_threads.max(1));
            let run = |(part, tape): (&[usize], &mut Tape)| {
                let (mut s1, mut sr, mut count) = (0.0, 0.0, 0.0);
                let mut carry: Option<Memory> = None;
                let len = config.rollout_steps;
                for (_, l, batch) in chunks(prepared, part, steps, len, len, n, m) {
                    let (loss, carried) = forward(w, out, &batch, carry.as_ref(), tape);
                    carry = Some(carried);
                    let wgt = (l * part.len()) as f64;
                    s1 += wgt * loss.one_step;
                    sr += wgt * loss.rollout;
                    count += wgt;
                }
                (s1, sr, count)
            };
            let jobs: Vec<_> = parts.into_iter().zip(self.tapes.iter_mut()).collect();
            let sums: Vec<(f64, f64, f64)> = on_threads(jobs, &run);
            for (a, b, c) in sums {
                s1 += a;
                sr += b;
                count += c;
            }
        }
        (s1 / count, sr / count)
    }
}
