use std::fmt;
use std::path::PathBuf;
use thiserror::Error;

/// An error in a data file, naming the file, the line and the field.
#[derive(Debug, Error)]
pub enum DataError {
    #[error("{}: cannot read the file: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}", Location { path, line: *line, field: field.as_deref(), message })]
    Invalid {
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The offending field, e.g. `pickups[3][1]` or `PICKUP_AND_DELIVERY_SECTION`.
        field: Option<String>,
        message: String,
    },
}

impl DataError {
    pub(crate) fn invalid(
        path: &std::path::Path,
        line: usize,
        field: Option<String>,
        message: impl Into<String>,
    ) -> Self {
        DataError::Invalid {
            path: path.to_path_buf(),
            line,
            field,
            message: message.into(),
        }
    }
}

struct Location<'a> {
    path: &'a PathBuf,
    line: usize,
    field: Option<&'a str>,
    message: &'a str,
}

impl fmt::Display for Location<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: ", self.path.display(), self.line)?;
        if let Some(field) = self.field {
            write!(f, "field `{field}`: ")?;
        }
        f.write_str(self.message)
    }
}

/// What a reader got from a file: the items that parsed, in file order, and
/// one error for each line it had to skip.
#[derive(Debug)]
pub struct Dataset<T> {
    pub items: Vec<T>,
    pub skipped: Vec<DataError>,
}

impl<T> Dataset<T> {
    /// The items, or the first error when any line was bad (with the count of
    /// the others, so a user fixing the file knows how much is wrong).
    pub fn strict(self) -> Result<Vec<T>, DataError> {
        let extra = self.skipped.len().saturating_sub(1);
        match self.skipped.into_iter().next() {
            None => Ok(self.items),
            Some(DataError::Invalid {
                path,
                line,
                field,
                message,
            }) if extra > 0 => Err(DataError::Invalid {
                path,
                line,
                field,
                message: format!("{message} (and {extra} more bad lines)"),
            }),
            Some(e) => Err(e),
        }
    }
}
