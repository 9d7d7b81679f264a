//! What a user names and sets by name: a rig's strategies, the plant presets, plant parameters
//! and gains. [`SpecError`] is that domain's one error, with a stable code per kind; the API and
//! the CLI say in which request field or option it happened.

/// A name that is not one of the rig's, or a value out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// A strategy the rig does not have.
    #[error("unknown strategy `{name}` for rig {rig}; it has: {has}")]
    UnknownStrategy {
        /// The name asked for.
        name: String,
        /// The rig.
        rig: &'static str,
        /// Its strategies, comma-separated.
        has: String,
    },
    /// A plant preset that does not exist.
    #[error("unknown preset `{name}`; presets: {has}")]
    UnknownPreset {
        /// The name asked for, quoted for a terminal.
        name: String,
        /// The presets, comma-separated.
        has: String,
    },
    /// No plant parameter has this name.
    #[error("unknown plant parameter `{0}`")]
    UnknownParameter(String),
    /// A plant parameter of the other rig.
    #[error("`{name}` is a parameter of the {of} rig, not of {not}")]
    OtherRig {
        /// The parameter.
        name: String,
        /// The rig it belongs to.
        of: &'static str,
        /// The rig it was set on.
        not: &'static str,
    },
    /// The strategy has no gain of this name.
    #[error("strategy {strategy} has no gain `{name}`")]
    UnknownGain {
        /// The strategy.
        strategy: &'static str,
        /// The name asked for.
        name: String,
    },
    /// NaN or infinite.
    #[error("`{0}` must be a finite number")]
    NotFinite(String),
    /// Outside the parameter's or gain's range.
    #[error("`{name}` = {value} is outside its range [{min}, {max}]{unit}")]
    OutOfRange {
        /// The parameter or gain.
        name: String,
        /// The value given.
        value: f64,
        /// Its least value.
        min: f64,
        /// Its greatest value.
        max: f64,
        /// ` UNIT`, or nothing for a pure number.
        unit: String,
    },
}

impl SpecError {
    /// The stable code (snake_case).
    pub fn code(&self) -> &'static str {
        match self {
            SpecError::UnknownStrategy { .. } => "unknown_strategy",
            SpecError::UnknownPreset { .. } => "unknown_preset",
            SpecError::UnknownParameter(_) | SpecError::OtherRig { .. } => "unknown_parameter",
            SpecError::UnknownGain { .. } => "unknown_gain",
            SpecError::NotFinite(_) | SpecError::OutOfRange { .. } => "out_of_range",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_its_code_and_sentence() {
        let e = SpecError::OutOfRange {
            name: "backlash_deg".into(),
            value: -1.0,
            min: 0.0,
            max: 5.0,
            unit: " deg".into(),
        };
        assert_eq!(e.code(), "out_of_range");
        assert_eq!(
            e.to_string(),
            "`backlash_deg` = -1 is outside its range [0, 5] deg"
        );
        assert_eq!(SpecError::NotFinite("kp".into()).code(), "out_of_range");
        assert_eq!(
            SpecError::UnknownParameter("x".into()).code(),
            "unknown_parameter"
        );
    }
}
