//! MIMO NARX wavelet-network model: evaluation, analytic Jacobian and the affine state-space
//! linearization the MPC re-builds every step. Reads the versioned JSON file written by
//! `thermorust.narx` (format "thermorust.narx", versions 1 to 3) and agrees with its numpy code.
//! Version 3 stores each distinct basis (r, P, Q) once in `bases`; outputs name theirs by index.
//! Version 4 adds neighbourhood outputs: `regressors` lists the (ascending) positions in X_t of
//! the entries a zone's function sees, and its basis is over those entries only. Its Jacobian row
//! is zero elsewhere, which the condensing's sparse-row path exploits.
//!
//! Regressor (physical units): X_t = [T(t-1), .., T(t-na), u(t-1), .., u(t-nb), w_1(t-1), ..,
//! w_nf(t-1)], T(t) = F(X_t). w_f are first-order filters of the heater powers (the heat stored in
//! the elements; version 2, `input_filters.time_constants_s`; none in version 1):
//! w_f(k) = a_f w_f(k-1) + (1 - a_f) u(k), a_f = exp(-Ts / tau_f), scaled like u.
//! Per zone j, on the scaled regressor x = (X - offset) / scale:
//!   F_j(x) = (x - r) P L + d + sum_s a_s e^{-rho_s/2} + sum_w a_w (q - rho_w) e^{-rho_w/2},
//!   rho = b^2 |(x - r) Q - c|^2,
//! plus x_j (the scaled T_j(t-1)) when the target is the increment; T_j = y_off_j + y_sc_j F_j.
use nalgebra::{DMatrix, DVector};
use serde::Deserialize;

use crate::error::{check_finite, MpcError};
use crate::model::StateSpace;

pub const FORMAT: &str = "thermorust.narx";
/// The version this build writes (Python writes it); versions 1..=VERSION are read.
pub const VERSION: u32 = 4;

#[derive(Deserialize)]
struct UnitsJson {
    coefficient: Vec<f64>,
    dilation: Vec<f64>,
    centre: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
struct BasisJson {
    r: Vec<f64>,
    /// Version 4: null is the identity (a full-rank neighbourhood basis).
    #[serde(rename = "P")]
    p: Option<Vec<Vec<f64>>>,
    #[serde(rename = "Q")]
    q: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
struct OutputJson {
    offset: f64,
    /// Versions 1 and 2: the basis inside every output.
    #[serde(flatten)]
    own: Option<BasisJson>,
    /// Version 3: index into `bases`.
    #[serde(default)]
    basis: Option<usize>,
    /// Version 4: the positions in X_t this output sees (absent: all of them).
    #[serde(default)]
    regressors: Option<Vec<usize>>,
    #[serde(rename = "L")]
    l: Vec<f64>,
    scaling_functions: UnitsJson,
    wavelets: UnitsJson,
}

#[derive(Deserialize)]
struct ScalingJson {
    y_offset: Vec<f64>,
    y_scale: Vec<f64>,
    u_offset: Vec<f64>,
    u_scale: Vec<f64>,
}

#[derive(Deserialize)]
struct FiltersJson {
    time_constants_s: Vec<f64>,
}

#[derive(Deserialize)]
struct ModelJson {
    format: String,
    version: u32,
    n_zones: usize,
    n_heaters: usize,
    output_lags: usize,
    input_lags: usize,
    sample_time_s: f64,
    target: String,
    /// Version 2; absent (no filters) in version 1.
    #[serde(default)]
    input_filters: Option<FiltersJson>,
    scaling: ScalingJson,
    /// Version 3: the distinct bases, stored once.
    #[serde(default)]
    bases: Vec<BasisJson>,
    outputs: Vec<OutputJson>,
    /// The model's validity domain: evaluated by the Python controller, skipped here on purpose.
    #[serde(default, rename = "validity_domain")]
    _validity_domain: Option<serde::de::IgnoredAny>,
}

/// One zone's output function, pre-digested for speed.
#[derive(Debug, Clone)]
struct ZoneFn {
    zone: usize,
    offset: f64,
    /// P L: the linear part as one weight vector on (x - r).
    theta: DVector<f64>,
    /// Unit centres (K x q), scaling functions first, then wavelets.
    centres: DMatrix<f64>,
    centre_sq: DVector<f64>,
    b2: DVector<f64>,
    coef: DVector<f64>,
    n_scaling: usize,
}

/// Zones sharing one centring r, whitening Q and neighbourhood compute z = (x - r) Q once.
#[derive(Debug, Clone)]
struct Group {
    /// Positions in X_t of the entries the group's zones see (None: all; r and Q are over them).
    index: Option<Vec<usize>>,
    r: DVector<f64>,
    /// Q^T (q x n): z = Q^T (x - r).
    qt: DMatrix<f64>,
    /// Q (n x q), for the gradient Q dF/dz.
    q: DMatrix<f64>,
    zones: Vec<ZoneFn>,
}

/// The identified NARX model (see the module docs).
#[derive(Debug, Clone)]
pub struct WaveletNarx {
    n_zones: usize,
    n_heaters: usize,
    output_lags: usize,
    input_lags: usize,
    /// Heater-filter poles a_f = exp(-Ts / tau_f).
    filter_poles: Vec<f64>,
    sample_time_s: f64,
    increment: bool,
    x_offset: DVector<f64>,
    x_scale: DVector<f64>,
    y_offset: DVector<f64>,
    y_scale: DVector<f64>,
    groups: Vec<Group>,
}

/// A JSON value as it appears in the file ("missing" when absent).
fn json_value(v: Option<&serde_json::Value>) -> String {
    v.map_or_else(|| "missing".to_string(), |v| v.to_string())
}

fn vector(name: &str, v: &[f64], len: usize) -> Result<DVector<f64>, MpcError> {
    if v.len() != len {
        return Err(MpcError::dimension(format!("narx model: {name}"), format!("{} entries", v.len()), len));
    }
    check_finite(name, v)?;
    Ok(DVector::from_column_slice(v))
}

/// Row-major nested list -> matrix with `rows` rows; `cols = None` takes the first row's length.
fn matrix(name: &str, m: &[Vec<f64>], rows: usize, cols: Option<usize>) -> Result<DMatrix<f64>, MpcError> {
    if m.len() != rows {
        return Err(MpcError::dimension(format!("narx model: {name}"), format!("{} rows", m.len()), rows));
    }
    let c = cols.unwrap_or_else(|| m.first().map_or(0, |r| r.len()));
    for (i, row) in m.iter().enumerate() {
        if row.len() != c {
            return Err(MpcError::dimension(
                format!("narx model: {name} row {i}"),
                format!("{} entries", row.len()),
                c,
            ));
        }
        check_finite(name, row)?;
    }
    Ok(DMatrix::from_fn(rows, c, |i, j| m[i][j]))
}

impl WaveletNarx {
    /// Parses and validates the model file text (format "thermorust.narx", versions 1 to 4).
    pub fn from_json(text: &str) -> Result<Self, MpcError> {
        let head: serde_json::Value =
            serde_json::from_str(text).map_err(|e| MpcError::ModelFormat(format!("not valid JSON ({e})")))?;
        match head.get("format").and_then(|v| v.as_str()) {
            Some(FORMAT) => {}
            _ => return Err(MpcError::model("format", json_value(head.get("format")), format!("{FORMAT:?}"))),
        }
        match head.get("version").and_then(|v| v.as_u64()) {
            Some(v) if (1..=VERSION as u64).contains(&v) => {}
            _ => {
                return Err(MpcError::model(
                    "version",
                    json_value(head.get("version")),
                    format!("1..={VERSION} (this build reads versions 1 to {VERSION})"),
                ))
            }
        }
        let m: ModelJson =
            serde_json::from_value(head).map_err(|e| MpcError::ModelFormat(format!("malformed file ({e})")))?;
        Self::from_parsed(m)
    }

    fn from_parsed(m: ModelJson) -> Result<Self, MpcError> {
        debug_assert_eq!(m.format, FORMAT);
        debug_assert!((1..=VERSION).contains(&m.version));
        let (nz, nh, na, nb) = (m.n_zones, m.n_heaters, m.output_lags, m.input_lags);
        let taus = match (&m.input_filters, m.version) {
            (Some(f), v) if v >= 2 => f.time_constants_s.clone(),
            (None, v) if v >= 2 => {
                return Err(MpcError::model(
                    "input_filters",
                    "missing",
                    "an object {\"time_constants_s\": [...]} (version 2)",
                ))
            }
            _ => Vec::new(),
        };
        if let Some(i) = taus.iter().position(|t| !(t.is_finite() && *t > 0.0)) {
            return Err(MpcError::model(
                format!("input_filters.time_constants_s[{i}]"),
                taus[i],
                "a finite number > 0 (s)",
            ));
        }
        for (name, v) in [("n_zones", nz), ("n_heaters", nh), ("output_lags", na), ("input_lags", nb)] {
            if v == 0 {
                return Err(MpcError::model(
                    name,
                    v,
                    format!(">= 1 (n_zones = {nz}, n_heaters = {nh}, output_lags = {na}, input_lags = {nb} must all be >= 1)"),
                ));
            }
        }
        if !(m.sample_time_s.is_finite() && m.sample_time_s > 0.0) {
            return Err(MpcError::model("sample_time_s", m.sample_time_s, "a finite number > 0"));
        }
        let increment = match m.target.as_str() {
            "level" => false,
            "increment" => true,
            t => return Err(MpcError::model("target", format!("{t:?}"), "\"level\", \"increment\"")),
        };
        let y_offset = vector("scaling.y_offset", &m.scaling.y_offset, nz)?;
        let y_scale = vector("scaling.y_scale", &m.scaling.y_scale, nz)?;
        let u_offset = vector("scaling.u_offset", &m.scaling.u_offset, nh)?;
        let u_scale = vector("scaling.u_scale", &m.scaling.u_scale, nh)?;
        for (name, v) in [("scaling.y_scale", &y_scale), ("scaling.u_scale", &u_scale)] {
            if let Some(i) = v.iter().position(|&s| s <= 0.0) {
                return Err(MpcError::model(
                    format!("{name}[{i}]"),
                    v[i],
                    "> 0 (scaling.y_scale and scaling.u_scale must be > 0)",
                ));
            }
        }
        let nf = taus.len();
        let n = nz * na + nh * (nb + nf);
        let x_offset = DVector::from_iterator(
            n,
            (0..na).flat_map(|_| y_offset.iter().copied()).chain((0..nb + nf).flat_map(|_| u_offset.iter().copied())),
        );
        let x_scale = DVector::from_iterator(
            n,
            (0..na).flat_map(|_| y_scale.iter().copied()).chain((0..nb + nf).flat_map(|_| u_scale.iter().copied())),
        );
        if m.outputs.len() != nz {
            return Err(MpcError::dimension(
                "narx model: outputs",
                format!("{} output functions", m.outputs.len()),
                format!("one per zone (n_zones = {nz})"),
            ));
        }
        let version = m.version;
        let parse_basis = |b: &BasisJson, len: usize, w: &dyn Fn(&str) -> String| -> Result<_, MpcError> {
            let r = vector(&w("r"), &b.r, len)?;
            let p = match &b.p {
                Some(p) => matrix(&w("P"), p, len, None)?,
                None if version >= 4 => DMatrix::identity(len, len),
                None => return Err(MpcError::model(w("P"), "null", "a list of rows (null = identity from version 4)")),
            };
            Ok((r, p, matrix(&w("Q"), &b.q, len, None)?))
        };
        // version 4: a basis is as long as the neighbourhood of the outputs that use it
        let mut want: Vec<Option<usize>> = vec![None; m.bases.len()];
        for o in &m.outputs {
            if let Some(w) = o.basis.and_then(|k| want.get_mut(k)) {
                w.get_or_insert(o.regressors.as_ref().map_or(n, |ix| ix.len()));
            }
        }
        let mut shared = Vec::with_capacity(m.bases.len());
        for (k, b) in m.bases.iter().enumerate() {
            let len = if m.version >= 4 { want[k].unwrap_or(b.r.len()) } else { n };
            shared.push(parse_basis(b, len, &|s: &str| format!("bases[{k}].{s}"))?);
        }
        if m.version >= 3 && shared.is_empty() {
            return Err(MpcError::model("bases", "absent or empty", "a non-empty list of {r, P, Q} (version 3)"));
        }
        let mut groups: Vec<Group> = Vec::new();
        // group of each shared basis, once one of its zones has been seen
        let mut group_of: Vec<Option<usize>> = vec![None; shared.len()];
        for (j, o) in m.outputs.iter().enumerate() {
            let w = |s: &str| format!("outputs[{j}].{s}");
            if !o.offset.is_finite() {
                return Err(MpcError::model(w("offset"), o.offset, "a finite number"));
            }
            let own;
            let (r, p, q) = match (m.version >= 3, o.basis, &o.own) {
                (true, Some(k), _) if k < shared.len() => {
                    let (r, p, q) = &shared[k];
                    (r, p, q)
                }
                (true, k, _) => {
                    return Err(MpcError::model(
                        w("basis"),
                        format!("{k:?}"),
                        format!("an index into bases (0..{})", shared.len()),
                    ))
                }
                (false, _, Some(b)) => {
                    own = parse_basis(b, n, &w)?;
                    (&own.0, &own.1, &own.2)
                }
                (false, _, None) => {
                    return Err(MpcError::model(
                        w("r/P/Q"),
                        "absent or malformed",
                        "r, P and Q in every output (versions 1 and 2)",
                    ))
                }
            };
            let index = match (&o.regressors, m.version >= 4) {
                (Some(ix), true) => {
                    let ok = !ix.is_empty() && ix.windows(2).all(|p| p[0] < p[1]) && ix.last().is_some_and(|&l| l < n);
                    if !ok {
                        return Err(MpcError::model(
                            w("regressors"),
                            format!("{ix:?}"),
                            format!("a non-empty strictly increasing list of positions in 0..{n}"),
                        ));
                    }
                    Some(ix.clone())
                }
                _ => None,
            };
            let len = index.as_ref().map_or(n, |ix| ix.len());
            if r.len() != len {
                return Err(MpcError::dimension(
                    format!("narx model: {}", w("basis")),
                    format!("{} entries", r.len()),
                    format!("{len} (the output's regressors)"),
                ));
            }
            let l = vector(&w("L"), &o.l, p.ncols())?;
            let qd = q.ncols();
            let ks = o.scaling_functions.coefficient.len();
            let kw = o.wavelets.coefficient.len();
            let mut coef = Vec::with_capacity(ks + kw);
            let mut dil = Vec::with_capacity(ks + kw);
            let mut cen: Vec<Vec<f64>> = Vec::with_capacity(ks + kw);
            for (name, u) in [("scaling_functions", &o.scaling_functions), ("wavelets", &o.wavelets)] {
                let k = u.coefficient.len();
                vector(&w(&format!("{name}.coefficient")), &u.coefficient, k)?;
                vector(&w(&format!("{name}.dilation")), &u.dilation, k)?;
                if let Some(i) = u.dilation.iter().position(|&b| b <= 0.0) {
                    return Err(MpcError::model(w(&format!("{name}.dilation[{i}]")), u.dilation[i], "> 0"));
                }
                matrix(&w(&format!("{name}.centre")), &u.centre, k, Some(qd))?;
                coef.extend_from_slice(&u.coefficient);
                dil.extend_from_slice(&u.dilation);
                cen.extend(u.centre.iter().cloned());
            }
            let k = ks + kw;
            if k > 0 && qd == 0 {
                return Err(MpcError::model(
                    w("Q"),
                    "a matrix with no columns",
                    format!(">= 1 column, since outputs[{j}] has {k} units"),
                ));
            }
            let centres = DMatrix::from_fn(k, qd, |i, c| cen[i][c]);
            let centre_sq = DVector::from_fn(k, |i, _| centres.row(i).norm_squared());
            let zf = ZoneFn {
                zone: j,
                offset: o.offset,
                theta: p * &l,
                centres,
                centre_sq,
                b2: DVector::from_iterator(k, dil.iter().map(|b| b * b)),
                coef: DVector::from_vec(coef),
                n_scaling: ks,
            };
            let slot = o.basis.filter(|_| m.version >= 3);
            let found = match slot.and_then(|k| group_of[k]) {
                Some(g) if groups[g].index == index => Some(g),
                _ => groups.iter().position(|g| g.index == index && &g.r == r && &g.q == q),
            };
            match found {
                Some(g) => groups[g].zones.push(zf),
                None => {
                    groups.push(Group { index, qt: q.transpose(), r: r.clone(), q: q.clone(), zones: vec![zf] });
                    if let Some(k) = slot {
                        group_of[k] = Some(groups.len() - 1);
                    }
                }
            }
        }
        Ok(Self {
            n_zones: nz,
            n_heaters: nh,
            output_lags: na,
            input_lags: nb,
            filter_poles: taus.iter().map(|t| (-m.sample_time_s / t).exp()).collect(),
            sample_time_s: m.sample_time_s,
            increment,
            x_offset,
            x_scale,
            y_offset,
            y_scale,
            groups,
        })
    }

    pub fn n_zones(&self) -> usize {
        self.n_zones
    }
    pub fn n_heaters(&self) -> usize {
        self.n_heaters
    }
    /// (output lags, input lags).
    pub fn lags(&self) -> (usize, usize) {
        (self.output_lags, self.input_lags)
    }
    /// Heater-filter poles a_f = exp(-Ts / tau_f) (empty for a version-1 model).
    pub fn filter_poles(&self) -> &[f64] {
        &self.filter_poles
    }
    pub fn n_regressors(&self) -> usize {
        self.x_offset.len()
    }
    pub fn sample_time_s(&self) -> f64 {
        self.sample_time_s
    }

    fn scaled(&self, regressor: &[f64]) -> Result<DVector<f64>, MpcError> {
        let n = self.n_regressors();
        if regressor.len() != n {
            return Err(MpcError::dimension(
                "regressor",
                format!("{} entries", regressor.len()),
                format!("{n} (n_zones*output_lags + n_heaters*(input_lags + filters))"),
            ));
        }
        check_finite("regressor", regressor)?;
        Ok(DVector::from_fn(n, |i, _| (regressor[i] - self.x_offset[i]) / self.x_scale[i]))
    }

    /// Core: scaled outputs g (Z) and, if wanted, the scaled gradients (n x Z, column j = dg_j/dx).
    fn eval_scaled(&self, xs: &DVector<f64>, want_grad: bool) -> (DVector<f64>, Option<DMatrix<f64>>) {
        let n = xs.len();
        let mut g = DVector::zeros(self.n_zones);
        let mut grad = if want_grad { Some(DMatrix::zeros(n, self.n_zones)) } else { None };
        for grp in &self.groups {
            let xc = match &grp.index {
                None => xs - &grp.r,
                Some(ix) => DVector::from_fn(ix.len(), |i, _| xs[ix[i]] - grp.r[i]),
            };
            let qd = grp.qt.nrows();
            let z = &grp.qt * &xc;
            let zz = z.norm_squared();
            let mut gz_all = if want_grad { DMatrix::zeros(qd, grp.zones.len()) } else { DMatrix::zeros(0, 0) };
            for (col, zf) in grp.zones.iter().enumerate() {
                let mut val = zf.theta.dot(&xc) + zf.offset;
                let k = zf.coef.len();
                if k > 0 {
                    let cz = &zf.centres * &z;
                    let mut wsum = 0.0;
                    let mut w = DVector::zeros(k);
                    for u in 0..k {
                        let rho = (zz - 2.0 * cz[u] + zf.centre_sq[u]).max(0.0) * zf.b2[u];
                        let ex = (-0.5 * rho).exp();
                        let (v, dfac) =
                            if u < zf.n_scaling { (ex, 1.0) } else { ((qd as f64 - rho) * ex, 2.0 + qd as f64 - rho) };
                        val += zf.coef[u] * v;
                        if want_grad {
                            // d/dz: -b^2 (z - c) e * (1 | 2 + q - rho)
                            let wu = -zf.coef[u] * zf.b2[u] * ex * dfac;
                            w[u] = wu;
                            wsum += wu;
                        }
                    }
                    if want_grad {
                        let mut gz = zf.centres.tr_mul(&w);
                        gz.axpy(wsum, &z, -1.0);
                        gz_all.set_column(col, &gz);
                    }
                }
                g[zf.zone] = val;
            }
            if let Some(gr) = grad.as_mut() {
                let gx = &grp.q * &gz_all;
                for (col, zf) in grp.zones.iter().enumerate() {
                    let mut c = gr.column_mut(zf.zone);
                    match &grp.index {
                        None => {
                            c.copy_from(&zf.theta);
                            if qd > 0 {
                                c += gx.column(col);
                            }
                        }
                        // the rest of the column stays zero: the zone does not see those entries
                        Some(ix) => {
                            for (i, &pos) in ix.iter().enumerate() {
                                c[pos] = zf.theta[i] + if qd > 0 { gx[(i, col)] } else { 0.0 };
                            }
                        }
                    }
                }
            }
        }
        if self.increment {
            for j in 0..self.n_zones {
                g[j] += xs[j];
                if let Some(gr) = grad.as_mut() {
                    gr[(j, j)] += 1.0;
                }
            }
        }
        (g, grad)
    }

    /// One-step prediction T(t) = F(X_t), deg C.
    pub fn evaluate(&self, regressor: &[f64]) -> Result<DVector<f64>, MpcError> {
        let xs = self.scaled(regressor)?;
        let (g, _) = self.eval_scaled(&xs, false);
        Ok(self.y_offset.clone() + self.y_scale.component_mul(&g))
    }

    /// F at every row of `regressors` (rows x n) -> (rows x Z), deg C: one pass per group of
    /// zones with matrix products over all rows (the heater fault detector predicts hundreds of
    /// counterfactual rows per step). Same numbers as `evaluate` row by row, up to rounding.
    pub fn evaluate_rows(&self, regressors: &DMatrix<f64>) -> Result<DMatrix<f64>, MpcError> {
        let (rows, n) = regressors.shape();
        if n != self.n_regressors() {
            return Err(MpcError::dimension(
                "regressors",
                format!("{n} columns"),
                format!("{} (n_zones*output_lags + n_heaters*(input_lags + filters))", self.n_regressors()),
            ));
        }
        check_finite("regressors", regressors.as_slice())?;
        let mut xs = regressors.clone();
        for (i, mut col) in xs.column_iter_mut().enumerate() {
            col.apply(|v| *v = (*v - self.x_offset[i]) / self.x_scale[i]);
        }
        let mut g = DMatrix::zeros(rows, self.n_zones);
        for grp in &self.groups {
            let m = grp.r.len();
            let xc = match &grp.index {
                None => DMatrix::from_fn(rows, m, |r, i| xs[(r, i)] - grp.r[i]),
                Some(ix) => DMatrix::from_fn(rows, m, |r, i| xs[(r, ix[i])] - grp.r[i]),
            };
            let qd = grp.q.ncols();
            let z = &xc * &grp.q;
            let zz: Vec<f64> = (0..rows).map(|r| z.row(r).norm_squared()).collect();
            for zf in &grp.zones {
                let mut val = &xc * &zf.theta;
                val.add_scalar_mut(zf.offset);
                let k = zf.coef.len();
                if k > 0 {
                    let cz = &z * zf.centres.transpose(); // rows x K
                    for u in 0..k {
                        let (csq, b2, a) = (zf.centre_sq[u], zf.b2[u], zf.coef[u]);
                        let wavelet = u >= zf.n_scaling;
                        for r in 0..rows {
                            let rho = (zz[r] - 2.0 * cz[(r, u)] + csq).max(0.0) * b2;
                            let ex = (-0.5 * rho).exp();
                            val[r] += a * if wavelet { (qd as f64 - rho) * ex } else { ex };
                        }
                    }
                }
                g.set_column(zf.zone, &val);
            }
        }
        let mut out = g;
        for j in 0..self.n_zones {
            let (off, sc) = (self.y_offset[j], self.y_scale[j]);
            let inc = self.increment;
            for r in 0..rows {
                let v = out[(r, j)] + if inc { xs[(r, j)] } else { 0.0 };
                out[(r, j)] = off + sc * v;
            }
        }
        Ok(out)
    }

    /// Output and analytic Jacobian dT(t)/dX_t (Z x n), physical units.
    pub fn evaluate_with_jacobian(&self, regressor: &[f64]) -> Result<(DVector<f64>, DMatrix<f64>), MpcError> {
        let xs = self.scaled(regressor)?;
        let (g, grad) = self.eval_scaled(&xs, true);
        let grad = grad.expect("gradient requested");
        let n = xs.len();
        let jac = DMatrix::from_fn(self.n_zones, n, |j, i| grad[(i, j)] * self.y_scale[j] / self.x_scale[i]);
        Ok((self.y_offset.clone() + self.y_scale.component_mul(&g), jac))
    }

    pub fn jacobian(&self, regressor: &[f64]) -> Result<DMatrix<f64>, MpcError> {
        Ok(self.evaluate_with_jacobian(regressor)?.1)
    }

    /// Affine state-space model at X_op (state = regressor):
    /// x+ = (S + B1 C) x + B2 u + B1 f, y = C x + f, with C = F_X(X_op), f = F(X_op) - C X_op;
    /// the heater filters enter S as a_f I and B2 as (1 - a_f) I.
    pub fn linearize(&self, regressor: &[f64]) -> Result<StateSpace, MpcError> {
        let (y_op, c) = self.evaluate_with_jacobian(regressor)?;
        let n = self.n_regressors();
        let (z, h) = (self.n_zones, self.n_heaters);
        let x_op = DVector::from_column_slice(regressor);
        let f = y_op - &c * &x_op;
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (z, n)).copy_from(&c);
        for k in 1..self.output_lags {
            for i in 0..z {
                a[(k * z + i, (k - 1) * z + i)] = 1.0;
            }
        }
        let oy = z * self.output_lags;
        for k in 1..self.input_lags {
            for i in 0..h {
                a[(oy + k * h + i, oy + (k - 1) * h + i)] = 1.0;
            }
        }
        let mut b = DMatrix::zeros(n, h);
        for i in 0..h {
            b[(oy + i, i)] = 1.0;
        }
        for (f, &a_f) in self.filter_poles.iter().enumerate() {
            let o = oy + (self.input_lags + f) * h;
            for i in 0..h {
                a[(o + i, o + i)] = a_f;
                b[(o + i, i)] = 1.0 - a_f;
            }
        }
        let mut e = DVector::zeros(n);
        e.rows_mut(0, z).copy_from(&f);
        StateSpace::new(a, b, c, DMatrix::zeros(z, h), e, f)
    }

    /// X_t from histories whose LAST row is the most recent (t-1): y_hist (rows x Z), u_hist (rows x H).
    /// The heater filters run over all of u_hist from 0 W (the history starts with the heaters cold).
    pub fn regressor(&self, y_hist: &DMatrix<f64>, u_hist: &DMatrix<f64>) -> Result<DVector<f64>, MpcError> {
        let (z, h) = (self.n_zones, self.n_heaters);
        if y_hist.ncols() != z
            || u_hist.ncols() != h
            || y_hist.nrows() < self.output_lags
            || u_hist.nrows() < self.input_lags
        {
            return Err(MpcError::dimension(
                "(y_hist, u_hist)",
                format!("shapes {:?} and {:?}", y_hist.shape(), u_hist.shape()),
                format!("(>= {}, {z}) and (>= {}, {h})", self.output_lags, self.input_lags),
            ));
        }
        let mut x = DVector::zeros(self.n_regressors());
        for k in 0..self.output_lags {
            let row = y_hist.nrows() - 1 - k;
            for i in 0..z {
                x[k * z + i] = y_hist[(row, i)];
            }
        }
        let oy = z * self.output_lags;
        for k in 0..self.input_lags {
            let row = u_hist.nrows() - 1 - k;
            for i in 0..h {
                x[oy + k * h + i] = u_hist[(row, i)];
            }
        }
        for (f, &a_f) in self.filter_poles.iter().enumerate() {
            let o = oy + (self.input_lags + f) * h;
            for i in 0..h {
                let w = u_hist.column(i).iter().fold(0.0, |w, &u| a_f * w + (1.0 - a_f) * u);
                x[o + i] = w;
            }
        }
        Ok(x)
    }

    /// X_{t+1} from X_t, the output y_t = T(t) and the input u_t (the shift of the state; the
    /// heater filters step w+ = a w + (1 - a) u_t).
    pub fn shift(&self, regressor: &[f64], y: &[f64], u: &[f64]) -> Result<DVector<f64>, MpcError> {
        let (n, z, h) = (self.n_regressors(), self.n_zones, self.n_heaters);
        if regressor.len() != n || y.len() != z || u.len() != h {
            return Err(MpcError::dimension(
                "shift (regressor, y, u)",
                format!("{}, {}, {} entries", regressor.len(), y.len(), u.len()),
                format!("{n}, {z}, {h}"),
            ));
        }
        let oy = z * self.output_lags;
        let ou = oy + h * self.input_lags;
        let mut x = DVector::zeros(n);
        x.rows_mut(0, z).copy_from_slice(y);
        x.rows_mut(z, oy - z).copy_from_slice(&regressor[..oy - z]);
        x.rows_mut(oy, h).copy_from_slice(u);
        x.rows_mut(oy + h, ou - oy - h).copy_from_slice(&regressor[oy..ou - h]);
        for (f, &a_f) in self.filter_poles.iter().enumerate() {
            let o = ou + f * h;
            for i in 0..h {
                x[o + i] = a_f * regressor[o + i] + (1.0 - a_f) * u[i];
            }
        }
        Ok(x)
    }
}

#[cfg(test)]
mod tests;
