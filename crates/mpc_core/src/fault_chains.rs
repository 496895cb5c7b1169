//! The heater fault detector's open-loop chains (python/thermorust/control/fault_detection.py has
//! the method and the tests on top of them): `horizon` chains are open at any time, one started at
//! each measured sample. Each holds a deviation from the measurement and its sensitivity to every
//! heater's effectiveness, propagated through the model's Jacobian at the measured regressor:
//!
//! eps(t) = J_y(X_t) [eps(t-1), ..., eps(t-na)] + r(t),   r(t) = y(t) - F(X_t)
//! s(t)   = J_y(X_t) [s(t-1), ..., s(t-na)] + D(t),       D_j = dF/dX . (heater j's inputs in X_t)
//!
//! One model evaluation with its Jacobian per sample; the chain that completes its horizon is
//! returned as (e [Z], S [Z x H]).
use crate::narx::WaveletNarx;
use crate::MpcError;

/// A completed chain: residual e [Z] and sensitivities S, row-major [Z x H].
pub type Chain = (Vec<f64>, Vec<f64>);

#[derive(Debug, Clone)]
pub struct FaultChains {
    z: usize,
    h: usize,
    na: usize,
    nb: usize,
    horizon: usize,
    poles: Vec<f64>,
    /// X_t: y lags (newest first), u lags (newest first), filter states (filter-major)
    x: Vec<f64>,
    /// [lag][zone][chain][1 + H]: eps then s_1..s_H
    ch: Vec<f64>,
    age: Vec<i64>,
    slot: usize,
    valid: usize,
}

impl FaultChains {
    pub fn new(
        n_zones: usize,
        n_heaters: usize,
        output_lags: usize,
        input_lags: usize,
        filter_poles: &[f64],
        horizon: usize,
    ) -> Result<Self, MpcError> {
        for (name, v) in [
            ("n_zones", n_zones),
            ("n_heaters", n_heaters),
            ("output_lags", output_lags),
            ("input_lags", input_lags),
            ("horizon", horizon),
        ] {
            if v < 1 {
                return Err(MpcError::setting(name, v, "an integer >= 1"));
            }
        }
        if let Some(p) = filter_poles.iter().find(|p| !(p.is_finite() && **p >= 0.0 && **p < 1.0)) {
            return Err(MpcError::setting("filter_poles", p, "poles in [0, 1)"));
        }
        let (z, h) = (n_zones, n_heaters);
        let nx = z * output_lags + h * (input_lags + filter_poles.len());
        Ok(Self {
            z,
            h,
            na: output_lags,
            nb: input_lags,
            horizon,
            poles: filter_poles.to_vec(),
            x: vec![0.0; nx],
            ch: vec![0.0; output_lags * z * horizon * (1 + h)],
            age: vec![-1; horizon],
            slot: 0,
            valid: 0,
        })
    }

    /// The plant at rest: past outputs y0 (all lags), past inputs u0 held for ever.
    pub fn reset(&mut self, y0: &[f64], u0: &[f64]) -> Result<(), MpcError> {
        self.check(y0, u0)?;
        let (z, h, oy) = (self.z, self.h, self.z * self.na);
        for lag in 0..self.na {
            self.x[lag * z..(lag + 1) * z].copy_from_slice(y0);
        }
        for lag in 0..self.nb + self.poles.len() {
            self.x[oy + lag * h..oy + (lag + 1) * h].copy_from_slice(u0);
        }
        self.valid = if y0.iter().all(|v| v.is_finite()) { self.na } else { 0 };
        self.age.iter_mut().for_each(|a| *a = -1);
        self.slot = 0;
        Ok(())
    }

    fn check(&self, y: &[f64], u: &[f64]) -> Result<(), MpcError> {
        if y.len() != self.z {
            return Err(MpcError::dimension("y", y.len(), self.z));
        }
        if u.len() != self.h {
            return Err(MpcError::dimension("u", u.len(), self.h));
        }
        if let Some(v) = u.iter().find(|v| !v.is_finite()) {
            return Err(MpcError::setting("u", v, "finite powers"));
        }
        Ok(())
    }

    /// One sample: the measured zone temperatures y(t) (any non-finite entry: no frame) and the
    /// input applied over the previous sample. Returns the chain that completes at this sample.
    pub fn update(&mut self, model: &WaveletNarx, y: &[f64], u: &[f64]) -> Result<Option<Chain>, MpcError> {
        self.check(y, u)?;
        if model.n_zones() != self.z || model.n_heaters() != self.h || model.n_regressors() != self.x.len() {
            return Err(MpcError::dimension("model regressor", model.n_regressors(), self.x.len()));
        }
        let (z, h, na, nb) = (self.z, self.h, self.na, self.nb);
        let (oy, ou) = (z * na, z * na + h * nb);
        // X_t: inputs up to u(t-1); the filter states follow u(t-1)
        self.x.copy_within(oy..ou - h, oy + h);
        self.x[oy..oy + h].copy_from_slice(u);
        for (f, a) in self.poles.iter().enumerate() {
            for (j, uj) in u.iter().enumerate() {
                let w = &mut self.x[ou + f * h + j];
                *w = a * *w + (1.0 - a) * uj;
            }
        }
        let measured = y.iter().all(|v| v.is_finite());
        let mut done = None;
        let f_t;
        if measured && self.age.iter().any(|a| *a >= 0) {
            let (f, jac) = model.evaluate_with_jacobian(&self.x)?;
            done = self.advance(y, f.as_slice(), &jac);
            f_t = f;
        } else {
            f_t = model.evaluate(&self.x)?;
        }
        let y_hist: Vec<f64> = if measured {
            self.valid += 1;
            y.to_vec()
        } else {
            self.age.iter_mut().for_each(|a| *a = -1); // no residual crosses a bridged sample
            self.valid = 0;
            f_t.as_slice().to_vec() // keeps the regressor defined; no chain starts on it
        };
        self.x.copy_within(0..oy - z, z);
        self.x[..z].copy_from_slice(&y_hist);
        if self.valid >= na {
            // open a chain at t: it predicts y(t+1) from measured outputs
            let w = 1 + h;
            for lag in 0..na {
                for zi in 0..z {
                    let base = ((lag * z + zi) * self.horizon + self.slot) * w;
                    self.ch[base..base + w].iter_mut().for_each(|v| *v = 0.0);
                }
            }
            self.age[self.slot] = 0;
        }
        self.slot = (self.slot + 1) % self.horizon;
        Ok(done)
    }

    fn advance(&mut self, y: &[f64], f: &[f64], jac: &crate::nalgebra::DMatrix<f64>) -> Option<Chain> {
        let (z, h, na, nb, nf, hz) = (self.z, self.h, self.na, self.nb, self.poles.len(), self.horizon);
        let (oy, ou) = (z * na, z * na + h * nb);
        let w = 1 + h;
        // one zone's row of chains at one lag
        let block = hz * w;
        // rhs [Z x (1 + H)]: the residual, then dF/d(effectiveness of heater j)
        let mut rhs = vec![0.0; z * w];
        for zi in 0..z {
            rhs[zi * w] = y[zi] - f[zi];
            for j in 0..h {
                let mut d = 0.0;
                for b in 0..nb {
                    d += jac[(zi, oy + b * h + j)] * self.x[oy + b * h + j];
                }
                for fi in 0..nf {
                    d += jac[(zi, ou + fi * h + j)] * self.x[ou + fi * h + j];
                }
                rhs[zi * w + 1 + j] = d;
            }
        }
        // new = J_y [lag-major chains] + rhs, for every chain and column at once
        let mut new = vec![0.0; z * block];
        for zi in 0..z {
            let out = &mut new[zi * block..(zi + 1) * block];
            for k in 0..na * z {
                let c = jac[(zi, k)];
                if c != 0.0 {
                    let src = &self.ch[k * block..(k + 1) * block];
                    out.iter_mut().zip(src).for_each(|(o, s)| *o += c * s);
                }
            }
            for chain in 0..hz {
                let o = &mut out[chain * w..(chain + 1) * w];
                o.iter_mut().zip(&rhs[zi * w..(zi + 1) * w]).for_each(|(o, r)| *o += r);
            }
        }
        if na > 1 {
            self.ch.copy_within(0..(na - 1) * z * block, z * block);
        }
        self.ch[..z * block].copy_from_slice(&new);
        self.age.iter_mut().filter(|a| **a >= 0).for_each(|a| *a += 1);
        let c = self.slot; // the chain opened `horizon` samples ago is the slot that opens next
        if self.age[c] < hz as i64 {
            return None;
        }
        self.age[c] = -1;
        let mut e = vec![0.0; z];
        let mut s = vec![0.0; z * h];
        for zi in 0..z {
            let m = &self.ch[zi * block + c * w..zi * block + (c + 1) * w];
            e[zi] = m[0];
            s[zi * h..(zi + 1) * h].copy_from_slice(&m[1..]);
        }
        Some((e, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_sizes_and_poles_are_named() {
        let err = FaultChains::new(3, 3, 2, 2, &[], 0).unwrap_err().to_string();
        assert!(err.contains("horizon"), "{err}");
        let err = FaultChains::new(3, 3, 2, 2, &[1.0], 8).unwrap_err().to_string();
        assert!(err.contains("filter_poles"), "{err}");
        let mut ch = FaultChains::new(3, 2, 2, 2, &[0.9], 8).unwrap();
        let err = ch.reset(&[21.0; 2], &[0.0; 2]).unwrap_err().to_string();
        assert!(err.contains('y'), "{err}");
        ch.reset(&[21.0; 3], &[0.0; 2]).unwrap();
        // the regressor: y lags, u lags, then the filter state, u0 held for ever
        assert_eq!(ch.x.len(), 3 * 2 + 2 * (2 + 1));
        assert!(ch.age.iter().all(|a| *a == -1) && ch.valid == 2);
    }
}
