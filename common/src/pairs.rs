//! Fixed-size pairs read from TOML exactly: serde's `[f64; 2]` takes the first two numbers of a
//! longer array and drops the rest, so `initial_states = [[1.0, 0.0, 2.0]]` would run as
//! `[1.0, 0.0]`. These readers refuse any other length (`#[serde(deserialize_with = ...)]`).

use serde::de::{Deserialize, Deserializer, Error};

fn exact<E: Error>(v: Vec<f64>) -> Result<[f64; 2], E> {
    <[f64; 2]>::try_from(v.as_slice()).map_err(|_| E::invalid_length(v.len(), &"2 numbers"))
}

/// One pair: exactly two numbers.
pub fn pair<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    exact(Vec::<f64>::deserialize(d)?)
}

/// A list of pairs, each exactly two numbers.
pub fn pairs<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<[f64; 2]>, D::Error> {
    Vec::<Vec<f64>>::deserialize(d)?
        .into_iter()
        .map(exact)
        .collect()
}

#[cfg(test)]
mod tests {
    #[derive(Debug, serde::Deserialize)]
    struct T {
        #[serde(deserialize_with = "super::pair")]
        one: [f64; 2],
        #[serde(deserialize_with = "super::pairs")]
        many: Vec<[f64; 2]>,
    }

    #[test]
    fn exactly_two_numbers() {
        let t: T = toml::from_str("one = [1.0, 2]\nmany = [[3.0, 4.0], [5.0, 6.0]]").unwrap();
        assert_eq!((t.one, t.many), ([1.0, 2.0], vec![[3.0, 4.0], [5.0, 6.0]]));
        for bad in [
            "one = [1.0, 2.0, 3.0]\nmany = []",
            "one = [1.0]\nmany = []",
            "one = [1.0, 2.0]\nmany = [[3.0, 4.0, 9.0]]",
            "one = [1.0, 2.0]\nmany = [[3.0]]",
        ] {
            let e = toml::from_str::<T>(bad).unwrap_err().to_string();
            assert!(e.contains("expected 2 numbers"), "{bad}: {e}");
        }
    }
}
