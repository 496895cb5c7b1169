//! `ConstraintSteps`: which prediction steps carry the soft output bounds. One meaning in Rust,
//! JSON and Python (Python asks `_core.mpc_resolved_constraint_steps` instead of re-implementing
//! the rule).
use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::error::MpcError;

/// The 1-based prediction steps that carry the output constraints.
///
/// JSON: the string `"all"`, the string `"first_quarter_last"`, or a list of steps such as
/// `[1, 5, 20]`. `null` is refused (it once meant "all" in Rust and "first_quarter_last" in
/// Python).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum ConstraintSteps {
    /// Every step 1..=Np.
    All,
    /// Steps 1, round(Np/4) and Np (round half to even, as Python's `round`, and at least 1),
    /// deduplicated and sorted: 1, 5, 20 at Np = 20. Stays valid when Np changes.
    #[default]
    FirstQuarterLast,
    /// These steps: strictly increasing, each in 1..=Np.
    Steps(Vec<usize>),
}

/// JSON names of the rule variants.
pub const CONSTRAINT_STEPS_ALL: &str = "all";
pub const CONSTRAINT_STEPS_FIRST_QUARTER_LAST: &str = "first_quarter_last";
const ALLOWED: &str = "\"all\", \"first_quarter_last\" or a non-empty list of 1-based prediction steps in 1..=np";

impl ConstraintSteps {
    /// The steps for horizon `np` (sorted, distinct; not validated for `Steps`).
    pub fn resolve(&self, np: usize) -> Vec<usize> {
        match self {
            ConstraintSteps::All => (1..=np).collect(),
            ConstraintSteps::FirstQuarterLast => {
                let quarter = ((np as f64 * 0.25).round_ties_even() as usize).max(1);
                let mut v = vec![1, quarter, np];
                v.sort_unstable();
                v.dedup();
                v
            }
            ConstraintSteps::Steps(s) => s.clone(),
        }
    }

    /// An explicit list must be non-empty, strictly increasing and within 1..=np.
    pub fn validate(&self, np: usize) -> Result<(), MpcError> {
        let ConstraintSteps::Steps(steps) = self else { return Ok(()) };
        if steps.is_empty() {
            return Err(MpcError::setting(
                "constraint_steps",
                "[]",
                format!("{ALLOWED} (or set output_upper = false for no output bound)"),
            ));
        }
        for (i, &k) in steps.iter().enumerate() {
            if k == 0 || k > np {
                return Err(MpcError::setting(
                    format!("constraint_steps[{i}]"),
                    k,
                    format!("1..={np} (steps are 1-based)"),
                ));
            }
            if i > 0 && k <= steps[i - 1] {
                return Err(MpcError::setting(
                    format!("constraint_steps[{i}]"),
                    k,
                    format!("steps strictly increasing: > constraint_steps[{}] = {}", i - 1, steps[i - 1]),
                ));
            }
        }
        Ok(())
    }
}

impl From<Vec<usize>> for ConstraintSteps {
    fn from(v: Vec<usize>) -> Self {
        ConstraintSteps::Steps(v)
    }
}

impl Serialize for ConstraintSteps {
    fn serialize<S: Serializer>(&self, ser: S) -> Result<S::Ok, S::Error> {
        match self {
            ConstraintSteps::All => ser.serialize_str(CONSTRAINT_STEPS_ALL),
            ConstraintSteps::FirstQuarterLast => ser.serialize_str(CONSTRAINT_STEPS_FIRST_QUARTER_LAST),
            ConstraintSteps::Steps(v) => v.serialize(ser),
        }
    }
}

impl<'de> Deserialize<'de> for ConstraintSteps {
    fn deserialize<D: Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        let v = serde_json::Value::deserialize(de)?;
        let refuse = |what: &str| D::Error::custom(format!("settings.constraint_steps = {what}; allowed: {ALLOWED}"));
        match &v {
            serde_json::Value::String(s) if s == CONSTRAINT_STEPS_ALL => Ok(ConstraintSteps::All),
            serde_json::Value::String(s) if s == CONSTRAINT_STEPS_FIRST_QUARTER_LAST => {
                Ok(ConstraintSteps::FirstQuarterLast)
            }
            serde_json::Value::Array(items) => items
                .iter()
                .map(|x| x.as_u64().and_then(|k| usize::try_from(k).ok()))
                .collect::<Option<Vec<usize>>>()
                .map(ConstraintSteps::Steps)
                .ok_or_else(|| refuse(&v.to_string())),
            _ => Err(refuse(&v.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_quarter_last_rounds_half_to_even_like_python() {
        let r = |np| ConstraintSteps::FirstQuarterLast.resolve(np);
        assert_eq!(r(20), vec![1, 5, 20]);
        assert_eq!(r(30), vec![1, 8, 30]); // 7.5 -> 8
        assert_eq!(r(10), vec![1, 2, 10]); // 2.5 -> 2 (half to even)
        assert_eq!(r(6), vec![1, 2, 6]); // 1.5 -> 2
        assert_eq!(r(2), vec![1, 2]); // 0.5 -> 0 -> clamped to 1
        assert_eq!(r(1), vec![1]);
        assert_eq!(ConstraintSteps::All.resolve(3), vec![1, 2, 3]);
    }

    #[test]
    fn json_forms_and_null() {
        let p = |s: &str| serde_json::from_str::<ConstraintSteps>(s);
        assert_eq!(p("\"all\"").unwrap(), ConstraintSteps::All);
        assert_eq!(p("\"first_quarter_last\"").unwrap(), ConstraintSteps::FirstQuarterLast);
        assert_eq!(p("[1, 5]").unwrap(), ConstraintSteps::Steps(vec![1, 5]));
        for bad in ["null", "\"some\"", "[1.5]", "[-1]", "3"] {
            let e = p(bad).unwrap_err().to_string();
            assert!(e.contains("settings.constraint_steps") && e.contains("first_quarter_last"), "{bad}: {e}");
        }
        for v in [ConstraintSteps::All, ConstraintSteps::FirstQuarterLast, ConstraintSteps::Steps(vec![2, 4])] {
            assert_eq!(p(&serde_json::to_string(&v).unwrap()).unwrap(), v);
        }
    }
}
