//! JSON has no NaN: `serde_json` writes NaN and the infinities as `null`. These readers take
//! `null` back as NaN (an infinity comes back as NaN too), so that a summary whose run went
//! non-finite still reads (`#[serde(deserialize_with = ...)]` on its float fields).

use serde::de::{Deserialize, Deserializer};

/// A float that may have been written as `null`.
#[derive(Debug, Clone, Copy)]
struct Real(f64);

impl<'de> Deserialize<'de> for Real {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Real(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN)))
    }
}

/// One number, or NaN for `null`.
pub fn one<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Real::deserialize(d).map(|r| r.0)
}

/// Two numbers, each NaN for `null`.
pub fn pair<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    <[Real; 2]>::deserialize(d).map(|p| p.map(|r| r.0))
}

/// A list of numbers, each NaN for `null`.
pub fn many<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Vec::<Real>::deserialize(d).map(|v| v.into_iter().map(|r| r.0).collect())
}

/// A list of pairs, each number NaN for `null`.
pub fn pairs<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
    Vec::<[Real; 2]>::deserialize(d).map(|v| v.into_iter().map(|p| p.map(|r| r.0)).collect())
}

#[cfg(test)]
mod tests {
    #[derive(Debug, serde::Serialize, serde::Deserialize)]
    struct T {
        #[serde(deserialize_with = "super::one")]
        one: f64,
        #[serde(deserialize_with = "super::pair")]
        pair: [f64; 2],
        #[serde(deserialize_with = "super::many")]
        many: Vec<f64>,
        #[serde(deserialize_with = "super::pairs")]
        pairs: Vec<[f64; 2]>,
    }

    #[test]
    fn non_finite_numbers_written_as_null_read_back_as_nan() {
        let t = T {
            one: f64::NAN,
            pair: [1.5, f64::INFINITY],
            many: vec![f64::NEG_INFINITY, 2.0],
            pairs: vec![[f64::NAN, 3.0]],
        };
        let json = serde_json::to_string(&t).unwrap();
        assert_eq!(
            json,
            r#"{"one":null,"pair":[1.5,null],"many":[null,2.0],"pairs":[[null,3.0]]}"#
        );
        let back: T = serde_json::from_str(&json).unwrap();
        assert!(back.one.is_nan() && back.pair[1].is_nan() && back.many[0].is_nan());
        assert_eq!(
            (back.pair[0], back.many[1], back.pairs[0][1]),
            (1.5, 2.0, 3.0)
        );
        assert!(back.pairs[0][0].is_nan());
        // A string is still an error.
        assert!(serde_json::from_str::<T>(&json.replace("null,2.0", "\"x\",2.0")).is_err());
    }
}
