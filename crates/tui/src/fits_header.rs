//! What the `h` overlay shows, without the interface state: the header
//! read from a replayed frame's file ([`FileHeader`], [`read`], the only
//! I/O) or the keys the recorder writes for a live frame ([`contents`]).
//! Plain data in, plain data out; it uses no other module of the crate, so
//! the state ([`crate::app`]) and the overlay ([`crate::header_view`]) can
//! both build on it.

use smfcouple_core::frame::Frame;
use smfcouple_io::fits::{
    FrameLocation, HeaderCard, HeaderKey, frame_header, read_location_header,
};

/// The header read from a replayed frame's file.
#[derive(Clone, Debug, PartialEq)]
pub struct FileHeader {
    /// The frame's file and HDU.
    pub source: FrameLocation,
    /// Its cards, or why they could not be read.
    pub cards: Result<Vec<HeaderCard>, String>,
}

/// Reads the header of the HDU `source` names.
pub fn read(source: &FrameLocation) -> FileHeader {
    FileHeader {
        source: source.clone(),
        cards: read_location_header(source).map_err(|e| e.to_string()),
    }
}

/// The overlay's title and cards, or a line saying why there are none:
/// the file's header of a replayed frame (`replaying`) once read into
/// `file`, else the keys the recorder writes for `frame` after which come
/// `scene_keys`.
pub fn contents(
    frame: Option<&Frame>,
    replaying: bool,
    file: Option<&FileHeader>,
    scene_keys: &[HeaderKey],
) -> (String, Result<Vec<HeaderCard>, String>) {
    let Some(frame) = frame else {
        return ("FITS header".into(), Err("no frame yet".into()));
    };
    let source = frame.meta.source.as_ref().and_then(|o| o.location());
    match (replaying, source) {
        (true, Some(source)) => {
            let title = format!("FITS header of {source}");
            match file {
                Some(h) if &h.source == source => (title, h.cards.clone()),
                _ => (title, Err("reading the header…".into())),
            }
        }
        _ => (
            format!(
                "FITS keys the recorder writes for frame {}",
                frame.meta.index
            ),
            Ok(frame_header(frame, scene_keys)),
        ),
    }
}

/// Lines of the overlay for [`contents`] (cards, or the one line saying
/// why there are none).
pub fn line_count(contents: &(String, Result<Vec<HeaderCard>, String>)) -> usize {
    contents.1.as_ref().map_or(1, |c| c.len().max(1))
}
