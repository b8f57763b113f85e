// What the pages built into the binary are: a digest of every file under `static/` (paths and bytes). Used
// by the build script, which hands it to the compiler so that a change under `static/` rebuilds the binary,
// and by the test that checks the binary serves the pages on disk. Plain `std`, so both can include it.

/// FNV-1a over each file's path relative to `dir` and its bytes, in path order; 16 hex digits.
pub fn static_digest(dir: &std::path::Path) -> String {
    fn walk(dir: &std::path::Path, root: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, root, out);
            } else if let Ok(relative) = path.strip_prefix(root) {
                out.push(relative.to_owned());
            }
        }
    }
    let mut files = Vec::new();
    walk(dir, dir, &mut files);
    files.sort();
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    let mut feed = |bytes: &[u8]| {
        for &b in bytes {
            hash ^= u64::from(b);
            hash = hash.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for file in &files {
        feed(file.to_string_lossy().as_bytes());
        feed(&[0]);
        feed(&std::fs::read(dir.join(file)).unwrap_or_default());
        feed(&[0]);
    }
    format!("{hash:016x}")
}
