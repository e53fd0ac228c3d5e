//! Errors of configuration and scenario loading.

use std::path::PathBuf;

/// A parameter or scenario value that cannot be used, or a file that cannot be read.
///
/// Every variant names the field (a dotted path such as `obstacles[0].diameter_m`) or the file,
/// so that the message says what to change.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A numeric field holds a value outside its allowed range (or NaN / infinity).
    #[error("{field} = {value}: {reason}")]
    Invalid {
        /// Dotted path of the field, e.g. `robot.cable_length_m`.
        field: String,
        /// The offending value, as written.
        value: String,
        /// What the value must satisfy.
        reason: String,
    },
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// The text is not valid TOML, or has an unknown, missing or mistyped key.
    /// The message of the TOML parser names the line, the column and the key.
    #[error("{origin}: {message}")]
    Parse {
        /// File name (or `<string>`).
        origin: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A value parsed, but failed validation; located in its file.
    #[error("{origin}:{line}: {inner}")]
    Located {
        /// File name (or `<string>`).
        origin: String,
        /// 1-based line of the offending key (0 if it could not be found).
        line: usize,
        /// The validation error.
        inner: Box<ConfigError>,
    },
}

impl ConfigError {
    /// Builds an [`ConfigError::Invalid`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        reason: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            field: field.into(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    /// The dotted field path of a validation error, if this is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } => Some(field),
            Self::Located { inner, .. } => inner.field(),
            _ => None,
        }
    }
}

/// Checks that `value` is finite and strictly positive.
pub fn check_positive(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            value,
            "must be a finite number > 0",
        ))
    }
}

/// Checks that `value` is finite and `>= 0`.
pub fn check_non_negative(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            value,
            "must be a finite number >= 0",
        ))
    }
}

/// Checks that `value` is finite.
pub fn check_finite(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            value,
            "must be a finite number",
        ))
    }
}

/// Checks that `value` lies in the closed interval `[lo, hi]`.
pub fn check_range(field: &str, value: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            value,
            format!("must lie in [{lo}, {hi}]"),
        ))
    }
}

/// Finds the 1-based line where the key at the dotted `field` path is written in `text`.
///
/// Paths look like `robot.cable_length_m` or `obstacles[1].path[0].t_s`. Returns `None`
/// if the text does not parse or the key is absent (a default value was used).
pub fn locate_field(text: &str, field: &str) -> Option<usize> {
    let doc = toml_edit::Document::parse(text).ok()?;
    let mut node = Node::Table(doc.as_table());
    let mut span = None;
    for part in field.split('.') {
        let (key, indices) = split_indices(part)?;
        let (key_span, child) = node.get(key)?;
        span = key_span.or(child.span()).or(span);
        node = child;
        for idx in indices {
            node = node.index(idx)?;
            span = node.span().or(span);
        }
    }
    let offset = span?.start.min(text.len());
    Some(text[..offset].matches('\n').count() + 1)
}

/// One place in a parsed TOML document: toml_edit keeps tables, items and values apart.
#[derive(Clone, Copy)]
enum Node<'a> {
    Item(&'a toml_edit::Item),
    Table(&'a toml_edit::Table),
    Value(&'a toml_edit::Value),
}

type Span = Option<std::ops::Range<usize>>;

impl<'a> Node<'a> {
    fn span(self) -> Span {
        match self {
            Node::Item(toml_edit::Item::Value(v)) | Node::Value(v) => v.span(),
            Node::Item(toml_edit::Item::Table(t)) | Node::Table(t) => t.span(),
            Node::Item(toml_edit::Item::ArrayOfTables(a)) => a.span(),
            Node::Item(toml_edit::Item::None) => None,
        }
    }

    fn get(self, key: &str) -> Option<(Span, Node<'a>)> {
        match self {
            Node::Item(toml_edit::Item::Table(t)) | Node::Table(t) => {
                let (k, v) = t.get_key_value(key)?;
                Some((k.span(), Node::Item(v)))
            }
            Node::Item(toml_edit::Item::Value(toml_edit::Value::InlineTable(t)))
            | Node::Value(toml_edit::Value::InlineTable(t)) => {
                let (k, v) = t.get_key_value(key)?;
                Some((k.span(), Node::Item(v)))
            }
            _ => None,
        }
    }

    fn index(self, idx: usize) -> Option<Node<'a>> {
        match self {
            Node::Item(toml_edit::Item::ArrayOfTables(a)) => a.get(idx).map(Node::Table),
            Node::Item(toml_edit::Item::Value(toml_edit::Value::Array(a)))
            | Node::Value(toml_edit::Value::Array(a)) => a.get(idx).map(Node::Value),
            _ => None,
        }
    }
}

fn split_indices(part: &str) -> Option<(&str, Vec<usize>)> {
    let mut it = part.split('[');
    let key = it.next()?;
    let mut out = Vec::new();
    for rest in it {
        out.push(rest.strip_suffix(']')?.parse().ok()?);
    }
    Some((key, out))
}

/// Parses TOML text into `T` and validates it, giving every error its origin and line.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &str,
    validate: impl FnOnce(&T) -> Result<(), ConfigError>,
) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        message: e.to_string(),
    })?;
    validate(&value).map_err(|e| {
        let line = e.field().and_then(|f| locate_field(text, f)).unwrap_or(0);
        ConfigError::Located {
            origin: origin.to_string(),
            line,
            inner: Box::new(e),
        }
    })?;
    Ok(value)
}

/// Reads a TOML file and parses it with [`parse_toml`].
pub fn read_toml<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    validate: impl FnOnce(&T) -> Result<(), ConfigError>,
) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_toml(&text, &path.display().to_string(), validate)
}
