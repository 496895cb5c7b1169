//! The active-set backend: the condensed QP rewritten in the inputs u (so the input bounds are
//! simple bounds), solved by the dense dual active-set method with bound fixing
//! (`crate::active_set`), and the solution converted back to moves du.
use std::time::Instant;

use nalgebra::DVector;

use super::{SolveStats, StepData};
use crate::active_set::{ActiveSetSettings, ActiveSetStatus, BoundFixingSolver, DenseQp};
use crate::qp::QpLayout;
use crate::settings::reference_at;
use crate::status::MpcStatus;

/// The dense QP in u and the solver state kept between steps (warm start, fixed bounds).
#[derive(Debug, Clone, Default)]
pub(super) struct ActiveSetBackend {
    dense: DenseQp,
    solver: BoundFixingSolver,
    /// Phi c, the part of every output row that moves to the right-hand side.
    phi_c: DVector<f64>,
    /// (row of Phi, sign) of every output row, in the order of the dense rows.
    out_rows: Vec<(usize, f64)>,
    /// The distinct rows of Phi in `out_rows`, ascending.
    used_rows: Vec<usize>,
}

impl ActiveSetBackend {
    /// The active-set solver on the QP written in the inputs u (see `fill_dense`); on success
    /// the solution, converted back to moves du, is in `z`.
    pub(super) fn solve(&mut self, d: &StepData<'_>, lay: &QpLayout, stats: &mut SolveStats, z: &mut Vec<f64>) -> bool {
        self.fill_dense(d, lay);
        let sv = &d.settings.solver;
        self.solver.inner.settings = ActiveSetSettings {
            max_iter: sv.active_set_max_iter as usize,
            tol_feas: sv.active_set_tol_feas,
            warm_start: sv.active_set_warm_start,
        };
        let ts = Instant::now();
        let st = self.solver.solve(&self.dense);
        stats.solve_time_s += ts.elapsed().as_secs_f64();
        stats.iterations += self.solver.iterations as u32;
        stats.solves += 1;
        stats.status = match st {
            ActiveSetStatus::Solved => MpcStatus::Solved,
            ActiveSetStatus::MaxIterations => MpcStatus::MaxIterations,
            ActiveSetStatus::Infeasible => MpcStatus::PrimalInfeasible,
            ActiveSetStatus::NotStrictlyConvex | ActiveSetStatus::NumericalError => MpcStatus::NumericalError,
            ActiveSetStatus::Unsolved => MpcStatus::SolverSetupFailed,
        };
        if st != ActiveSetStatus::Solved {
            return false;
        }
        let (nu, nc) = (lay.nu, lay.nc);
        let zu = &self.solver.z;
        z.clear();
        for j in 0..nc {
            for c in 0..nu {
                let prev = if j == 0 { d.u_base[c] } else { zu[(j - 1) * nu + c] };
                z.push(zu[j * nu + c] - prev);
            }
        }
        z.extend(zu.iter().skip(lay.n_du()));
        true
    }

    /// The condensed QP in the inputs z = [u_0..u_{Nc-1} | slacks] instead of the moves:
    /// du = T z - c with du_0 = u_0 - u_base, du_j = u_j - u_{j-1}. Then the input bounds are
    /// simple bounds (cheap for the active-set method), H_u = T'HT, g_u = T'(g - Hc),
    /// A_u = A T and b_u = b + A c. All candidate output rows of `lay` are included (the solver
    /// prices rows itself, so no screening here).
    fn fill_dense(&mut self, d: &StepData<'_>, lay: &QpLayout) {
        let (s, reference) = (d.settings, d.reference);
        let (nu, ny, nc, ndu, n) = (lay.nu, lay.ny, lay.nc, lay.n_du(), lay.n());
        let n_mv = if lay.move_limits { 2 * (nc - 1) * nu } else { 0 };
        let (n_up, n_lo, n_st) = (lay.rows_up.len(), lay.rows_lo.len(), lay.n_st());
        let n_circ = lay.n_circ();
        let m = n_mv + n_circ + n_up + n_lo + 2 * n_st;
        let q = &mut self.dense;
        q.resize(n, m);

        // g - H c (c = u_base on block 0; H has no du-slack cross terms), before H is overwritten.
        q.g.copy_from(&d.obj.g);
        let ub = DVector::from_column_slice(d.u_base);
        q.g.rows_mut(0, ndu).gemv(-1.0, &d.obj.h.view((0, 0), (ndu, nu)), &ub, 1.0);
        // Difference blocks in ascending order: block j+1 is still the original when j reads it.
        q.h.as_mut_slice().copy_from_slice(d.obj.h.as_slice()); // (a slice copy: nalgebra's walks elements)
        for j in 0..nc.saturating_sub(1) {
            for c in 0..nu {
                let (a, b) = (j * nu + c, (j + 1) * nu + c);
                for r in 0..ndu {
                    q.h[(r, a)] -= q.h[(r, b)];
                }
            }
        }
        for j in 0..nc.saturating_sub(1) {
            for c in 0..nu {
                let (a, b) = (j * nu + c, (j + 1) * nu + c);
                for col in 0..ndu {
                    q.h[(a, col)] -= q.h[(b, col)];
                }
                q.g[a] -= q.g[b];
            }
        }

        // Simple bounds: inputs (the first move also within du_max of u_base), slacks >= 0.
        for j in 0..nc {
            for c in 0..nu {
                let (mut lo, mut hi) = (s.u_min.get(c), s.u_max.get(c));
                if let (0, Some(dm)) = (j, &s.du_max) {
                    lo = lo.max(d.u_base[c] - dm.get(c));
                    hi = hi.min(d.u_base[c] + dm.get(c));
                }
                q.lb[j * nu + c] = lo;
                q.ub[j * nu + c] = hi;
            }
        }
        for i in ndu..n {
            q.lb[i] = 0.0;
            q.ub[i] = f64::INFINITY;
        }

        // General rows, one column of A' each: move limits of later moves, then output rows.
        let mut col = 0;
        if let (true, Some(dm)) = (lay.move_limits, &s.du_max) {
            for sign in [1.0, -1.0] {
                for j in 1..nc {
                    for c in 0..nu {
                        let mut a = q.at.column_mut(col);
                        a.fill(0.0);
                        a[j * nu + c] = sign;
                        a[(j - 1) * nu + c] = -sign;
                        q.b[col] = dm.get(c);
                        col += 1;
                    }
                }
            }
        }
        // Supply circuits: sum of the circuit's inputs u_j <= limit, every move j.
        for j in 0..nc {
            for circ in &s.circuits {
                let mut a = q.at.column_mut(col);
                a.fill(0.0);
                for &c in &circ.heaters {
                    a[j * nu + c] = 1.0;
                }
                q.b[col] = circ.limit_w;
                col += 1;
            }
        }
        // Phi c: the part of each output row that moves to the right-hand side.
        let phi = &d.pred.phi;
        if self.phi_c.len() != phi.nrows() {
            self.phi_c = DVector::zeros(phi.nrows());
        }
        // Only at the output rows the QP uses (a few of the Np steps), column by column in the
        // order of a dense product: the same values.
        self.out_rows.clear();
        self.out_rows.extend(lay.rows_up.iter().map(|&(k, i)| ((k - 1) * ny + i, 1.0)));
        self.out_rows.extend(lay.rows_lo.iter().map(|&(k, i)| ((k - 1) * ny + i, -1.0)));
        if lay.terminal {
            for sign in [1.0, -1.0] {
                self.out_rows.extend((0..ny).map(|i| ((lay.np - 1) * ny + i, sign)));
            }
        }
        self.used_rows.clear();
        self.used_rows.extend(self.out_rows.iter().map(|r| r.0));
        self.used_rows.sort_unstable();
        self.used_rows.dedup();
        {
            let (ps, ld) = (phi.as_slice(), phi.nrows());
            for &row in &self.used_rows {
                self.phi_c[row] = 0.0;
            }
            for (c, &u) in d.u_base.iter().enumerate() {
                let col = &ps[c * ld..(c + 1) * ld];
                for &row in &self.used_rows {
                    self.phi_c[row] += u * col[row];
                }
            }
        }
        let (n_su, n_sl, nslack) = (lay.n_su(), lay.n_sl(), n - ndu);
        let first_out = col;
        for (rows, sign) in [(&lay.rows_up, 1.0), (&lay.rows_lo, -1.0)] {
            for &(k, i) in rows.iter() {
                let row = (k - 1) * ny + i;
                let y0 = d.pred.y0[row];
                let mut a = q.at.column_mut(col);
                a.rows_mut(ndu, nslack).fill(0.0);
                q.b[col] = if sign > 0.0 {
                    a[ndu + i] = -1.0;
                    s.output_upper_limit(reference_at(reference, ny, k, i), i) - y0 + self.phi_c[row]
                } else {
                    a[ndu + n_su + i] = -1.0;
                    -s.output_lower_limit(reference_at(reference, ny, k, i), i) + y0 - self.phi_c[row]
                };
                col += 1;
            }
        }
        // The terminal rows: |y_Np - r| <= tol + s_t.
        let np = lay.np;
        if let (true, Some(tol)) = (lay.terminal, &s.terminal_tolerance) {
            for sign in [1.0, -1.0] {
                for i in 0..ny {
                    let row = (np - 1) * ny + i;
                    let y0 = d.pred.y0[row];
                    let mut a = q.at.column_mut(col);
                    a.rows_mut(ndu, nslack).fill(0.0);
                    a[ndu + n_su + n_sl + i] = -1.0;
                    let (r, t) = (reference_at(reference, ny, np, i), tol.get(i));
                    q.b[col] = if sign > 0.0 { r + t - y0 + self.phi_c[row] } else { -(r - t) + y0 - self.phi_c[row] };
                    col += 1;
                }
            }
        }
        // The du part of the output columns: rows of Phi T (column j minus column j + nu, the
        // next move of the same heater), transposed in blocks of 16 rows so that both the reads
        // (columns of Phi) and the writes (16 columns of A') stay in cache.
        let (ps, ld) = (phi.as_slice(), phi.nrows());
        let ats = q.at.as_mut_slice();
        for (blk, chunk) in self.out_rows.chunks(16).enumerate() {
            let c0 = first_out + blk * 16;
            for j in 0..ndu {
                let src = &ps[j * ld..(j + 1) * ld];
                if j + nu < ndu {
                    let next = &ps[(j + nu) * ld..(j + nu + 1) * ld];
                    for (t, &(row, sign)) in chunk.iter().enumerate() {
                        ats[(c0 + t) * n + j] = sign * (src[row] - next[row]);
                    }
                } else {
                    for (t, &(row, sign)) in chunk.iter().enumerate() {
                        ats[(c0 + t) * n + j] = sign * src[row];
                    }
                }
            }
        }
        debug_assert_eq!(col, m);
    }
}
