//! Signals read from CSV: a header row names the channels, each further row is one sample.

use std::path::Path;

use pastel_stl::{Formula, Trace};

use crate::ToolFormula;

use crate::Error;

/// A signal held in memory: channel names and row-major `f64` samples, all finite.
#[derive(Clone, Debug, PartialEq)]
pub struct Signal {
    channels: Vec<String>,
    values: Vec<f64>,
}

impl Signal {
    /// Builds a signal from channel names and row-major values.
    ///
    /// # Errors
    /// [`Error::Signal`] for no channels, duplicate names, a ragged buffer or a non-finite value.
    pub fn new(channels: Vec<String>, values: Vec<f64>) -> Result<Self, Error> {
        if channels.is_empty() {
            return Err(Error::signal(None, "no channels"));
        }
        for (i, name) in channels.iter().enumerate() {
            if channels[..i].contains(name) {
                return Err(Error::signal(
                    None,
                    format!("channel `{name}` appears twice"),
                ));
            }
        }
        if !values.len().is_multiple_of(channels.len()) {
            return Err(Error::signal(
                None,
                "values do not split into whole samples",
            ));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            let (t, c) = (i / channels.len(), i % channels.len());
            return Err(Error::signal(
                None,
                format!(
                    "non-finite value {} at sample {t}, channel `{}`",
                    values[i], channels[c]
                ),
            ));
        }
        Ok(Signal { channels, values })
    }

    /// Reads a CSV file; see [`Signal::from_csv_str`].
    ///
    /// # Errors
    /// [`Error::Io`] if the file cannot be read, otherwise as [`Signal::from_csv_str`].
    pub fn from_csv_path(path: &Path) -> Result<Self, Error> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_csv_str(&text)
    }

    /// Parses CSV text: a header of channel names, then one row of numbers per sample.
    /// Fields are trimmed; lines starting with `#` are comments.
    ///
    /// # Errors
    /// [`Error::Signal`] naming the line for a ragged row, a field that is not a number, or a
    /// NaN/infinite value (which also names the sample and channel).
    pub fn from_csv_str(text: &str) -> Result<Self, Error> {
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .comment(Some(b'#'))
            .from_reader(text.as_bytes());
        let csv_error = |e: csv::Error| {
            let line = e.position().map(|p| p.line());
            Error::signal(line, e.to_string())
        };
        let channels: Vec<String> = reader
            .headers()
            .map_err(csv_error)?
            .iter()
            .map(str::to_owned)
            .collect();
        if channels.iter().all(String::is_empty) {
            return Err(Error::signal(
                Some(1),
                "missing header row of channel names",
            ));
        }
        let mut values = Vec::new();
        for (t, record) in reader.records().enumerate() {
            let record = record.map_err(csv_error)?;
            let line = record.position().map(|p| p.line());
            for (field, name) in record.iter().zip(&channels) {
                let v: f64 = field.parse().map_err(|_| {
                    Error::signal(
                        line,
                        format!("`{field}` (channel `{name}`) is not a number"),
                    )
                })?;
                if !v.is_finite() {
                    return Err(Error::signal(
                        line,
                        format!("non-finite value {v} at sample {t}, channel `{name}`"),
                    ));
                }
                values.push(v);
            }
        }
        Self::new(channels, values)
    }

    /// The channel names, in column order.
    pub fn channels(&self) -> &[String] {
        &self.channels
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.values.len() / self.channels.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The samples as a [`Trace`] for `pastel-stl`.
    pub fn trace(&self) -> Trace<'_, f64> {
        // The shape was checked at construction.
        Trace::new(&self.values, self.channels.len()).expect("signal shape checked in Signal::new")
    }

    /// Parses `spec` against this signal's channel names.
    ///
    /// # Errors
    /// [`Error::Spec`], rendered with a caret under the offending text.
    pub fn parse_spec(&self, spec: &str) -> Result<Box<ToolFormula>, Error> {
        let names: Vec<&str> = self.channels.iter().map(String::as_str).collect();
        let mut formula = Box::new(Formula::empty());
        formula.load(spec, &names).map_err(|error| Error::Spec {
            error,
            rendered: error.with_source(spec).to_string(),
        })?;
        Ok(formula)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_header_comments_and_whitespace() {
        let s = Signal::from_csv_str("# trajectory\n x , y\n1, 2\n 3 ,4\n").unwrap();
        assert_eq!(s.channels(), ["x", "y"]);
        assert_eq!(s.len(), 2);
        assert_eq!(s.trace().sample(1), &[3.0, 4.0]);
    }

    #[test]
    fn bad_rows_name_their_line() {
        for (text, line, needle) in [
            ("x,y\n1,2\n3\n", Some(3), "found record with 1 field"),
            (
                "x,y\n1,2\n3,abc\n",
                Some(3),
                "`abc` (channel `y`) is not a number",
            ),
            (
                "x,y\n1,2\n3,NaN\n",
                Some(3),
                "non-finite value NaN at sample 1, channel `y`",
            ),
            (
                "x,y\n1,inf\n",
                Some(2),
                "non-finite value inf at sample 0, channel `y`",
            ),
            ("x,x\n1,2\n", None, "channel `x` appears twice"),
        ] {
            match Signal::from_csv_str(text) {
                Err(Error::Signal { line: l, message }) => {
                    assert_eq!(l, line, "{text:?}");
                    assert!(message.contains(needle), "{text:?}: {message}");
                }
                other => panic!("{text:?}: {other:?}"),
            }
        }
    }
}
