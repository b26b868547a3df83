//! Reads a JSON `null` back as NaN where an `f64` field may hold "no value" (a safety event of a
//! rule with no reading, such as `ft_unavailable`). `serde_json` writes a non-finite `f64` as
//! `null`, and a plain `f64` field then refuses its own file: use
//! `#[serde(deserialize_with = "controllers::nan_as_null::deserialize")]` on such fields.

use serde::{Deserialize, Deserializer};

pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[cfg(test)]
mod tests {
    use crate::safety::{Rule, SafetyAction, SafetyEvent};

    #[test]
    fn an_event_without_a_reading_survives_its_own_json() {
        let e = SafetyEvent {
            time_s: 1.0,
            rule: Rule::FtUnavailable,
            value: f64::NAN,
            limit: 0.0,
            action: SafetyAction::Retract,
            measured_at_s: 1.0,
        };
        let text = serde_json::to_string(&e).expect("serialises");
        assert!(text.contains("\"value\":null"), "{text}");
        let back: SafetyEvent = serde_json::from_str(&text).expect("reads its own JSON");
        assert!(back.value.is_nan());
        assert_eq!((back.rule, back.limit), (Rule::FtUnavailable, 0.0));
    }
}
