//! Reading a user's file with a ceiling on its size: a path to a device that never ends, or to
//! a file far larger than any of its kind, is refused before it fills the memory. A regular
//! file says its size, so one too large is refused before a byte of it is read.

use std::io::Read as _;
use std::path::Path;

use crate::Error;

/// The bytes of the file at `path`, at most `limit` of them (`what` names the kind of file in
/// the error, e.g. "a scenario file").
///
/// # Errors
/// [`Error::Io`] if it cannot be opened or read, [`Error::File`] if it is larger than `limit`.
pub fn read_limited(path: &Path, limit: usize, what: &str) -> Result<Vec<u8>, Error> {
    let io = |source| Error::Io {
        path: path.to_owned(),
        source,
    };
    let too_large = || {
        Error::file(
            path,
            format!("larger than {limit} bytes, the limit of {what}"),
        )
    };
    let file = std::fs::File::open(path).map_err(io)?;
    if let Ok(metadata) = file.metadata()
        && metadata.is_file()
        && metadata.len() > limit as u64
    {
        return Err(too_large());
    }
    let mut bytes = Vec::new();
    file.take(limit as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() > limit {
        return Err(too_large());
    }
    Ok(bytes)
}

/// [`read_limited`] of a UTF-8 text file.
///
/// # Errors
/// As [`read_limited`]; [`Error::Io`] (of kind `InvalidData`) if the bytes are not UTF-8.
pub fn read_text_limited(path: &Path, limit: usize, what: &str) -> Result<String, Error> {
    String::from_utf8(read_limited(path, limit, what)?).map_err(|e| Error::Io {
        path: path.to_owned(),
        source: std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text: {}", e.utf8_error()),
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_past_its_limit_is_refused_and_one_at_it_is_read() {
        let dir = std::env::temp_dir().join(format!("pastel-file-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ten.txt");
        std::fs::write(&path, "0123456789").unwrap();
        assert_eq!(
            read_text_limited(&path, 10, "a test file").unwrap(),
            "0123456789"
        );
        let e = read_limited(&path, 9, "a test file").unwrap_err();
        assert!(matches!(e, Error::File { .. }), "{e}");
        assert!(
            e.to_string()
                .contains("larger than 9 bytes, the limit of a test file")
        );
        std::fs::write(&path, [0xff, 0xfe]).unwrap();
        let e = read_text_limited(&path, 10, "a test file").unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
        let missing = read_limited(&dir.join("missing"), 10, "a test file").unwrap_err();
        assert!(matches!(missing, Error::Io { .. }), "{missing}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_device_that_never_ends_stops_at_the_limit() {
        let e = read_limited(Path::new("/dev/zero"), 1000, "a test file").unwrap_err();
        assert!(matches!(e, Error::File { .. }), "{e}");
    }
}
