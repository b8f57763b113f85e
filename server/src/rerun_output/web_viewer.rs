//! The Rerun web viewer of the SDK's version (0.36.3), from `re_web_viewer_server`'s built-in files: its
//! wasm-bindgen script and its Wasm. carina's pages load them under `/rerun/0.36.3/` and start the viewer in a
//! canvas of their own, so that the page can drive its time; the version in the path lets a browser keep them.

use std::sync::LazyLock;

use re_web_viewer_server::WebViewerData;

/// The viewer's version: the SDK's, which writes the recordings it reads.
pub const VIEWER_VERSION: &str = "0.36.3";

static DATA: LazyLock<Option<WebViewerData>> = LazyLock::new(|| WebViewerData::load(None).ok());

/// The Wasm gzipped (about a quarter of its size), compressed the first time it is asked for.
static WASM_GZIP: LazyLock<Option<Vec<u8>>> = LazyLock::new(|| {
    use std::io::Write;
    let wasm = DATA.as_ref()?.viewer_wasm();
    let mut encoder = flate2::write::GzEncoder::new(
        Vec::with_capacity(wasm.len() / 3),
        flate2::Compression::default(),
    );
    encoder.write_all(wasm).ok()?;
    encoder.finish().ok()
});

/// One of the viewer's files.
pub struct ViewerFile {
    pub bytes: &'static [u8],
    pub media_type: &'static str,
    /// The bytes are gzipped (`Content-Encoding: gzip`).
    pub gzipped: bool,
    /// The size of the file itself, which the viewer's loader shows its progress against.
    pub length: usize,
}

/// The file `name` (`re_viewer.js` or `re_viewer_bg.wasm`), gzipped where `gzip` is accepted and it pays.
/// Blocks the first time the Wasm is asked for gzipped (a second or two): call it off the async threads.
pub fn viewer_file(name: &str, gzip: bool) -> Option<ViewerFile> {
    let data = DATA.as_ref()?;
    match name {
        "re_viewer.js" => Some(ViewerFile {
            bytes: data.viewer_js(),
            media_type: "text/javascript",
            gzipped: false,
            length: data.viewer_js().len(),
        }),
        "re_viewer_bg.wasm" => {
            let wasm = data.viewer_wasm();
            let packed = gzip.then(|| WASM_GZIP.as_deref()).flatten();
            Some(ViewerFile {
                bytes: packed.unwrap_or(wasm),
                media_type: "application/wasm",
                gzipped: packed.is_some(),
                length: wasm.len(),
            })
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    #[test]
    fn the_viewers_files_are_served_and_the_gzip_is_the_wasm() {
        let js = viewer_file("re_viewer.js", true).unwrap();
        assert!(!js.gzipped);
        assert!(std::str::from_utf8(js.bytes).unwrap().contains("WebHandle"));
        let plain = viewer_file("re_viewer_bg.wasm", false).unwrap();
        assert_eq!(&plain.bytes[..4], b"\0asm");
        let packed = viewer_file("re_viewer_bg.wasm", true).unwrap();
        assert!(packed.gzipped && packed.bytes.len() < plain.bytes.len() / 2);
        let mut unpacked = Vec::new();
        flate2::read::GzDecoder::new(packed.bytes)
            .read_to_end(&mut unpacked)
            .unwrap();
        assert!(unpacked == plain.bytes, "the gzip is the Wasm itself");
        assert_eq!(packed.length, plain.bytes.len());
        assert!(viewer_file("index.html", false).is_none());
    }
}
