//! Reading the files a user names, safely: only regular files (opening a FIFO blocks, a
//! device such as `/dev/zero` reads without end), and never more bytes than the purpose
//! allows, so a wrong path gives a clear error instead of a hang or an exhausted memory.

use std::io::Read;
use std::path::Path;

/// Checks that `path` is a regular file of at most `max_bytes` (following links), without
/// opening it; returns its length.
pub fn check_regular_file(path: &Path, max_bytes: u64) -> std::io::Result<u64> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a folder, not a file"
        } else {
            "not a regular file (a FIFO, socket or device)"
        };
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("it is {what}"),
        ));
    }
    if meta.len() > max_bytes {
        return Err(too_large(meta.len(), max_bytes));
    }
    Ok(meta.len())
}

fn too_large(len: u64, max_bytes: u64) -> std::io::Error {
    std::io::Error::new(
        std::io::ErrorKind::InvalidInput,
        format!("it is {len} bytes, more than the {max_bytes} allowed for it"),
    )
}

/// The bytes of a regular file of at most `max_bytes` ([`check_regular_file`]); a file that
/// grows past the bound while it is read is refused too.
pub fn read_file(path: &Path, max_bytes: u64) -> std::io::Result<Vec<u8>> {
    let len = check_regular_file(path, max_bytes)?;
    let mut bytes = Vec::with_capacity(len as usize);
    std::fs::File::open(path)?
        .take(max_bytes.saturating_add(1))
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large(bytes.len() as u64, max_bytes));
    }
    Ok(bytes)
}

/// [`read_file`] as UTF-8 text.
pub fn read_text(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    String::from_utf8(read_file(path, max_bytes)?)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_folders_and_oversized_files_are_refused_without_reading() {
        // /dev/zero would read forever; it is refused from its metadata.
        let e = read_file(Path::new("/dev/zero"), 1 << 20).unwrap_err();
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let dir = std::env::temp_dir();
        assert!(
            read_file(&dir, 1 << 20)
                .unwrap_err()
                .to_string()
                .contains("folder")
        );
        let f = dir.join(format!("mosaicnav-input-{}", std::process::id()));
        std::fs::write(&f, [7u8; 100]).unwrap();
        assert_eq!(read_file(&f, 100).unwrap().len(), 100);
        assert!(
            read_file(&f, 99)
                .unwrap_err()
                .to_string()
                .contains("100 bytes")
        );
        std::fs::remove_file(&f).unwrap();
    }
}
