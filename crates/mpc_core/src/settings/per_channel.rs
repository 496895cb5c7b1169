//! `PerChannel`: a setting given once for every channel, or once per channel.
use serde::{Deserialize, Serialize};

use crate::error::MpcError;

/// A value given once for every channel, or once per channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerChannel {
    Scalar(f64),
    Vector(Vec<f64>),
}

impl PerChannel {
    /// Value for channel `i` (a scalar applies to all channels). Call `check_len` first.
    #[inline]
    pub fn get(&self, i: usize) -> f64 {
        match self {
            PerChannel::Scalar(v) => *v,
            PerChannel::Vector(v) => v[i],
        }
    }

    pub fn values(&self) -> &[f64] {
        match self {
            PerChannel::Scalar(v) => std::slice::from_ref(v),
            PerChannel::Vector(v) => v,
        }
    }

    /// A vector must have exactly `n` entries (`what` names the channel kind, e.g. "zones").
    pub fn check_len(&self, name: &str, n: usize, what: &str) -> Result<(), MpcError> {
        match self {
            PerChannel::Scalar(_) => Ok(()),
            PerChannel::Vector(v) if v.len() == n => Ok(()),
            PerChannel::Vector(v) => Err(MpcError::dimension(
                format!("settings.{name}"),
                format!("{} entries", v.len()),
                format!("a scalar or one entry per {what} ({n})"),
            )),
        }
    }

    pub(crate) fn check_values(&self, name: &str, allow_zero: bool, allow_negative: bool) -> Result<(), MpcError> {
        if let PerChannel::Vector(v) = self {
            if v.is_empty() {
                return Err(MpcError::setting(name, "[]", "a scalar or a non-empty list with one entry per channel"));
            }
        }
        for (i, &v) in self.values().iter().enumerate() {
            let bad = !v.is_finite() || (!allow_negative && v < 0.0) || (!allow_zero && v == 0.0);
            if bad {
                let allowed = match (allow_negative, allow_zero) {
                    (true, _) => "a finite number",
                    (false, true) => "a finite number >= 0",
                    (false, false) => "a finite number > 0",
                };
                return Err(MpcError::setting(format!("{name}[{i}]"), v, allowed));
            }
        }
        Ok(())
    }
}

impl From<f64> for PerChannel {
    fn from(v: f64) -> Self {
        PerChannel::Scalar(v)
    }
}
impl From<Vec<f64>> for PerChannel {
    fn from(v: Vec<f64>) -> Self {
        PerChannel::Vector(v)
    }
}
