//! Strict JSON bodies: one value and nothing after it, no key twice in an object (serde_json
//! alone would take trailing bytes, and the last of two equal keys, without a word).

use serde::de::{Deserialize, Deserializer, MapAccess, SeqAccess, Visitor};

use crate::ServiceError;
use crate::error::path_error;

/// Parses a JSON body, naming the path of the offending field (`tasks[3].deadline`).
pub fn parse_json<T: serde::de::DeserializeOwned>(body: &[u8]) -> Result<T, ServiceError> {
    let de = &mut serde_json::Deserializer::from_slice(body);
    let value = serde_path_to_error::deserialize(&mut *de).map_err(path_error)?;
    de.end()
        .map_err(|e| ServiceError::Invalid { field: None, message: format!("malformed JSON body: {e}") })?;
    let de = &mut serde_json::Deserializer::from_slice(body);
    serde_path_to_error::deserialize::<_, UniqueKeys>(de).map_err(path_error)?;
    Ok(value)
}

/// Any JSON value whose objects have no key twice.
struct UniqueKeys;

impl<'de> Deserialize<'de> for UniqueKeys {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UniqueKeys)
    }
}

impl<'de> Visitor<'de> for UniqueKeys {
    type Value = UniqueKeys;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self, A::Error> {
        let mut seen = std::collections::HashSet::new();
        while let Some(key) = map.next_key::<String>()? {
            if !seen.insert(key.clone()) {
                return Err(serde::de::Error::custom(format!("the key {key:?} appears twice")));
            }
            map.next_value::<UniqueKeys>()?;
        }
        Ok(self)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self, A::Error> {
        while seq.next_element::<UniqueKeys>()?.is_some() {}
        Ok(self)
    }

    fn visit_bool<E>(self, _: bool) -> Result<Self, E> {
        Ok(self)
    }

    fn visit_i64<E>(self, _: i64) -> Result<Self, E> {
        Ok(self)
    }

    fn visit_u64<E>(self, _: u64) -> Result<Self, E> {
        Ok(self)
    }

    fn visit_f64<E>(self, _: f64) -> Result<Self, E> {
        Ok(self)
    }

    fn visit_str<E>(self, _: &str) -> Result<Self, E> {
        Ok(self)
    }

    fn visit_unit<E>(self) -> Result<Self, E> {
        Ok(self)
    }
}

/// Whether a request's `Content-Type` is JSON: `application/json`, a `+json` type, or none
/// (a client that sends JSON without saying so is served).
pub fn is_json(content_type: Option<&str>) -> bool {
    let Some(value) = content_type else { return true };
    let media = value.split(';').next().unwrap_or("").trim().to_ascii_lowercase();
    media == "application/json" || (media.starts_with("application/") && media.ends_with("+json"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_value_with_unique_keys_or_a_named_refusal() {
        let ok: serde_json::Value = parse_json(br#"{"a": [1, {"b": 2}], "c": null} "#).unwrap();
        assert_eq!(ok["a"][1]["b"], 2);
        let trailing = parse_json::<serde_json::Value>(br#"{"a": 1} x"#).unwrap_err();
        assert!(trailing.to_string().contains("trailing"), "{trailing}");
        let twice = parse_json::<serde_json::Value>(br#"{"tasks": [{"id": "t1", "id": "t2"}]}"#).unwrap_err();
        assert!(twice.field_name().is_some_and(|f| f.starts_with("tasks[0]")), "{twice}");
        assert!(twice.to_string().contains("twice"), "{twice}");
    }

    #[test]
    fn json_content_types() {
        for ok in [
            None,
            Some("application/json"),
            Some("Application/JSON; charset=utf-8"),
            Some("application/merge-patch+json"),
        ] {
            assert!(is_json(ok), "{ok:?}");
        }
        for bad in [Some("text/plain"), Some("application/x-www-form-urlencoded"), Some("")] {
            assert!(!is_json(bad), "{bad:?}");
        }
    }
}
