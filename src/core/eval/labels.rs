//! Labels of evaluation clips, read from their names: a `_`-separated field
//! or a regular expression's one capture group. Pure string work; the IO
//! side (`crate::evaluate`) hands in file stems.

use regex::Regex;

/// One clip's ground truth: `label` decides relevance (Bandai: the content,
/// `walk`), `fine` refines it (Bandai: the style, `normal`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Labelled {
    pub name: String,
    pub label: String,
    pub fine: Option<String>,
}

/// How a label is read from a name. Fields are numbered from 1, as a person
/// counts them: `dataset-2_walk_normal_001` has field 1 `dataset-2`, field 2
/// `walk` (the content), field 3 `normal` (the style), field 4 `001` (the
/// take).
#[derive(Debug, Clone)]
pub struct LabelRule {
    kind: Kind,
}

#[derive(Debug, Clone)]
enum Kind {
    /// 1-based field of the name split on `_`.
    Field(usize),
    /// A pattern with exactly one capture group.
    Regex(Regex),
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LabelError {
    #[error("label fields are numbered from 1 (field 1 of `a_b` is `a`), got 0")]
    ZeroField,
    #[error("label pattern {pattern:?} is not a valid regular expression: {message}")]
    BadRegex { pattern: String, message: String },
    #[error("label pattern {pattern:?} must have exactly one capture group, it has {groups}")]
    CaptureGroups { pattern: String, groups: usize },
    #[error("{name:?} has {fields} `_`-separated fields, so no field {field}")]
    MissingField {
        name: String,
        field: usize,
        fields: usize,
    },
    #[error("{name:?} does not match the label pattern {pattern:?}")]
    NoMatch { name: String, pattern: String },
    #[error("the label read from {name:?} is empty")]
    Empty { name: String },
}

impl LabelRule {
    /// Field `field` (1-based) of the name split on `_`.
    pub fn field(field: usize) -> Result<Self, LabelError> {
        if field == 0 {
            return Err(LabelError::ZeroField);
        }
        Ok(Self {
            kind: Kind::Field(field),
        })
    }

    /// The first (only) capture group of `pattern`, searched anywhere in
    /// the name.
    pub fn regex(pattern: &str) -> Result<Self, LabelError> {
        let re = Regex::new(pattern).map_err(|e| LabelError::BadRegex {
            pattern: pattern.to_owned(),
            message: e.to_string(),
        })?;
        // captures_len counts the implicit whole-match group 0.
        let groups = re.captures_len().saturating_sub(1);
        if groups != 1 {
            return Err(LabelError::CaptureGroups {
                pattern: pattern.to_owned(),
                groups,
            });
        }
        Ok(Self {
            kind: Kind::Regex(re),
        })
    }

    /// The label of the clip named `name` (a file stem).
    pub fn apply(&self, name: &str) -> Result<String, LabelError> {
        let label = match &self.kind {
            Kind::Field(field) => {
                let fields: Vec<&str> = name.split('_').collect();
                let value = field
                    .checked_sub(1)
                    .and_then(|i| fields.get(i))
                    .ok_or_else(|| LabelError::MissingField {
                        name: name.to_owned(),
                        field: *field,
                        fields: fields.len(),
                    })?;
                (*value).to_owned()
            }
            Kind::Regex(re) => re
                .captures(name)
                .and_then(|c| c.get(1))
                .map(|m| m.as_str().to_owned())
                .ok_or_else(|| LabelError::NoMatch {
                    name: name.to_owned(),
                    pattern: re.as_str().to_owned(),
                })?,
        };
        if label.is_empty() {
            return Err(LabelError::Empty {
                name: name.to_owned(),
            });
        }
        Ok(label)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bandai_names_give_content_as_field_2_and_style_as_field_3() {
        let name = "dataset-2_walk-turn-left_elderly_004";
        assert_eq!(
            LabelRule::field(1).unwrap().apply(name).unwrap(),
            "dataset-2"
        );
        assert_eq!(
            LabelRule::field(2).unwrap().apply(name).unwrap(),
            "walk-turn-left"
        );
        assert_eq!(LabelRule::field(3).unwrap().apply(name).unwrap(), "elderly");
        assert!(matches!(
            LabelRule::field(5).unwrap().apply(name),
            Err(LabelError::MissingField { .. })
        ));
        assert_eq!(LabelRule::field(0).unwrap_err(), LabelError::ZeroField);
    }

    #[test]
    fn a_label_pattern_needs_exactly_one_group_and_a_match() {
        let rule = LabelRule::regex(r"^[^_]+_([a-z-]+)_").unwrap();
        assert_eq!(rule.apply("dataset-2_run_active_001").unwrap(), "run");
        assert!(matches!(
            rule.apply("nounderscore"),
            Err(LabelError::NoMatch { .. })
        ));
        assert!(matches!(
            LabelRule::regex("(a)(b)"),
            Err(LabelError::CaptureGroups { groups: 2, .. })
        ));
        assert!(matches!(
            LabelRule::regex("no group"),
            Err(LabelError::CaptureGroups { groups: 0, .. })
        ));
        assert!(matches!(
            LabelRule::regex("(unclosed"),
            Err(LabelError::BadRegex { .. })
        ));
    }
}
