//! `run_sequence`: a whole power sequence, sequential or as a two-thread pipeline
//! (integration on this thread, camera zone means on a worker; bit-identical either way).
use super::Simulator;
use crate::error::{invalid, Result};

impl Simulator {
    /// Checks for `run_sequence`: every row is validated before anything runs.
    fn validate_sequence(&self, powers: &[f64], sample_time_s: f64) -> Result<()> {
        let nh = self.n_heaters();
        if !(sample_time_s.is_finite() && sample_time_s > 0.0 && sample_time_s <= 1e6) {
            return Err(invalid("sample_time_s", sample_time_s, "finite value in (0, 1e6] s"));
        }
        if powers.len() % nh != 0 {
            return Err(invalid(
                "powers_w",
                format!("{} values", powers.len()),
                format!("a multiple of n_heaters = {nh}"),
            ));
        }
        let pmax = self.cfg.heaters.p_max_w;
        for (k, &v) in powers.iter().enumerate() {
            if !(v.is_finite() && (0.0..=pmax).contains(&v)) {
                return Err(invalid(
                    &format!("powers_w[{}, {}]", k / nh, k % nh),
                    v,
                    format!("finite value in [0, {pmax}] W"),
                ));
            }
        }
        Ok(())
    }

    /// Row k of the result: zone temperatures measured at k*Ts, before powers[k] is applied for
    /// [k Ts, (k+1) Ts). `powers` is row-major [n][n_heaters]. All rows are validated first.
    pub fn run_sequence(&mut self, powers: &[f64], sample_time_s: f64) -> Result<Vec<f64>> {
        self.validate_sequence(powers, sample_time_s)?;
        let nh = self.n_heaters();
        let n = powers.len() / nh;
        let two_cores = std::thread::available_parallelism().is_ok_and(|c| c.get() >= 2);
        // The realistic camera needs heater and previous-step state at capture: sequential.
        if two_cores && n >= PIPELINE_MIN_SAMPLES && self.optics.is_none() {
            Ok(self.run_pipelined(powers, sample_time_s))
        } else {
            Ok(self.run_sequential(powers, sample_time_s))
        }
    }

    /// `run_sequence` on one thread, whatever the job size (tests compare it with the pipeline).
    pub fn run_sequence_sequential(&mut self, powers: &[f64], sample_time_s: f64) -> Result<Vec<f64>> {
        self.validate_sequence(powers, sample_time_s)?;
        Ok(self.run_sequential(powers, sample_time_s))
    }

    /// `run_sequence` through the two-thread pipeline, whatever the job size (ideal camera only).
    pub fn run_sequence_pipelined(&mut self, powers: &[f64], sample_time_s: f64) -> Result<Vec<f64>> {
        self.validate_sequence(powers, sample_time_s)?;
        if self.optics.is_some() {
            return Ok(self.run_sequential(powers, sample_time_s));
        }
        Ok(self.run_pipelined(powers, sample_time_s))
    }

    fn run_sequential(&mut self, powers: &[f64], sample_time_s: f64) -> Vec<f64> {
        let (nh, nz) = (self.n_heaters(), self.n_zones());
        let n = powers.len() / nh;
        let mut out = vec![0.0; n * nz];
        for k in 0..n {
            self.zone_temperatures(&mut out[k * nz..(k + 1) * nz]);
            self.powers.copy_from_slice(&powers[k * nh..(k + 1) * nh]);
            self.advance_unchecked(sample_time_s);
        }
        out
    }

    /// Two threads: this one integrates and snapshots the sheet at each sample (in chunks), a
    /// worker computes the camera zone means of finished chunks. Each sample's means depend only
    /// on its snapshot and frame index (counter-based noise), so the output is bit-identical to
    /// `run_sequential`. When the worker lags (camera work is the larger share), this thread
    /// also takes queued chunks, which balances the load and keeps going if the worker is
    /// starved of CPU.
    fn run_pipelined(&mut self, powers: &[f64], sample_time_s: f64) -> Vec<f64> {
        use std::collections::VecDeque;
        use std::sync::{Condvar, Mutex};
        struct Chunk<'a> {
            frame0: u64,
            snaps: Vec<f64>,
            out: &'a mut [f64],
        }
        struct Shared<'a> {
            queue: VecDeque<Chunk<'a>>,
            pool: Vec<Vec<f64>>,
            done: bool,
        }
        let (nh, nz, ne) = (self.n_heaters(), self.n_zones(), self.n_elements());
        let n = powers.len() / nh;
        let mut out = vec![0.0; n * nz];
        let camera = self.camera.clone();
        let seed = self.seed;
        let state = Mutex::new(Shared { queue: VecDeque::new(), pool: Vec::new(), done: false });
        let ready = Condvar::new();
        let process = |c: Chunk| -> Vec<f64> {
            for (j, (snap, o)) in c.snaps.chunks_exact(ne).zip(c.out.chunks_exact_mut(nz)).enumerate() {
                camera.zone_means_fast(snap, seed, c.frame0 + j as u64, o);
            }
            c.snaps
        };
        // Poisoning needs a panic, which these loops cannot raise; recover the guard anyway.
        let lock = || state.lock().unwrap_or_else(|e| e.into_inner());
        std::thread::scope(|sc| {
            sc.spawn(|| loop {
                let mut g = lock();
                while g.queue.is_empty() && !g.done {
                    g = ready.wait(g).unwrap_or_else(|e| e.into_inner());
                }
                let Some(c) = g.queue.pop_front() else { break };
                drop(g);
                let buf = process(c);
                lock().pool.push(buf);
            });
            for (ci, (p_chunk, o_chunk)) in
                powers.chunks(PIPELINE_CHUNK * nh).zip(out.chunks_mut(PIPELINE_CHUNK * nz)).enumerate()
            {
                let mut snaps = lock().pool.pop().unwrap_or_default();
                snaps.clear();
                let frame0 = self.frame;
                for p in p_chunk.chunks_exact(nh) {
                    snaps.extend_from_slice(&self.t);
                    self.frame += 1;
                    self.powers.copy_from_slice(p);
                    self.advance_unchecked(sample_time_s);
                }
                let mut g = lock();
                g.queue.push_back(Chunk { frame0, snaps, out: o_chunk });
                ready.notify_one();
                let last = (ci + 1) * PIPELINE_CHUNK >= n;
                // Help when the worker is behind by more than the chunk it is on.
                let help = if g.queue.len() >= 2 && !last { g.queue.pop_front() } else { None };
                drop(g);
                if let Some(c) = help {
                    let buf = process(c);
                    lock().pool.push(buf);
                }
            }
            lock().done = true;
            ready.notify_all();
            // Drain what is left alongside the worker.
            loop {
                let c = lock().queue.pop_front();
                match c {
                    Some(c) => {
                        process(c);
                    }
                    None => break,
                }
            }
        });
        out
    }
}

/// Samples per pipeline chunk: 64 x 600 elements is 300 KB of snapshots, a few chunks in flight.
const PIPELINE_CHUNK: usize = 64;
/// Below this, thread start-up and hand-over cost more than the overlap saves.
const PIPELINE_MIN_SAMPLES: usize = 4 * PIPELINE_CHUNK;
