//! A small safe handle over cfitsio (through `fitsio::sys`).
//!
//! The high-level `fitsio` crate panics on non-UTF-8 paths and on some
//! unexpected states, writes EXTNAME '_PRIMARY' and cannot update keys, so
//! the few calls this module needs are wrapped here instead: open/create,
//! HDU moves, image parameters, pixel reads and writes, header cards and
//! the tile-compression settings. Every call checks cfitsio's status and
//! returns a [`RawError`]; nothing here panics.

use fitsio::sys;
use std::ffi::{CString, c_char, c_int, c_void};
use std::ptr;

/// cfitsio status codes this crate reacts to (fitsio.h).
pub(super) const END_OF_FILE: i32 = 107;
pub(super) const READ_ERROR: i32 = 108;
pub(super) const NO_END: i32 = 210;
pub(super) const UNKNOWN_REC: i32 = 252;
/// A value does not fit the type asked for (BZERO/BSCALE scaling beyond f32).
pub(super) const OVERFLOW_ERR: i32 = -11;
pub(super) const NUM_OVERFLOW: i32 = 412;

/// HDU type codes (fitsio.h).
pub(super) const IMAGE_HDU: i32 = 0;

/// BITPIX codes for images we create.
pub(super) const BYTE_IMG: i32 = 8;
pub(super) const FLOAT_IMG: i32 = -32;
/// BITPIX 16 with BZERO 32768, written by cfitsio.
pub(super) const USHORT_IMG: i32 = 20;

const TFLOAT: c_int = 42;
const TUSHORT: c_int = 20;

/// Tile-compression algorithms (fitsio.h).
pub(super) const RICE_1: i32 = 11;
pub(super) const GZIP_2: i32 = 22;

/// A failed cfitsio call: its status code and cfitsio's own words.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RawError {
    pub status: i32,
    pub text: String,
}

impl std::fmt::Display for RawError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} (cfitsio status {})", self.text, self.status)
    }
}

pub(super) type RawResult<T> = Result<T, RawError>;

/// Turns a non-zero status into a [`RawError`], with the status text and
/// the most recent message of cfitsio's error stack (which is then cleared).
fn check(status: c_int) -> RawResult<()> {
    if status == 0 {
        return Ok(());
    }
    let mut buf = [0 as c_char; 81];
    // SAFETY: ffgerr writes at most 30 characters plus NUL into the buffer.
    unsafe { sys::ffgerr(status, buf.as_mut_ptr()) };
    let mut text = c_buf_to_string(&buf);
    let mut last = String::new();
    loop {
        let mut msg = [0 as c_char; 81];
        // SAFETY: ffgmsg writes at most 80 characters plus NUL.
        let n = unsafe { sys::ffgmsg(msg.as_mut_ptr()) };
        if n == 0 {
            break;
        }
        let m = c_buf_to_string(&msg);
        if !m.is_empty() {
            last = m;
        }
    }
    if !last.is_empty() && !last.eq_ignore_ascii_case(&text) {
        text = format!("{text}: {last}");
    }
    Err(RawError { status, text })
}

/// The result of a cfitsio open call: a handle it gave back alongside an
/// error is closed, and a missing handle is an error.
fn opened(ptr: *mut sys::fitsfile, status: c_int) -> RawResult<()> {
    if status != 0 && !ptr.is_null() {
        let mut s2 = 0;
        // SAFETY: cfitsio returned a pointer we own.
        unsafe { sys::ffclos(ptr, &mut s2) };
    }
    check(status)?;
    if ptr.is_null() {
        return Err(RawError {
            status: 0,
            text: "cfitsio returned no file".into(),
        });
    }
    Ok(())
}

fn c_buf_to_string(buf: &[c_char]) -> String {
    let bytes: Vec<u8> = buf
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| c as u8)
        .collect();
    String::from_utf8_lossy(&bytes).trim_end().to_string()
}

fn cstring(s: &str) -> RawResult<CString> {
    CString::new(s).map_err(|_| RawError {
        status: 0,
        text: format!("text {s:?} contains a NUL byte"),
    })
}

/// One header card: keyword, raw value text (strings keep their quotes),
/// comment.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Card {
    pub name: String,
    pub value: String,
    pub comment: String,
}

/// An open FITS file. Closed on drop; [`Handle::close`] reports errors.
pub(super) struct Handle {
    ptr: *mut sys::fitsfile,
    /// The bytes of a file opened in memory, with the pointer and size
    /// cfitsio was given the addresses of (it keeps them while open).
    _mem: Option<Box<MemFile>>,
}

struct MemFile {
    _data: Vec<u8>,
    ptr: *mut c_void,
    size: usize,
}

// cfitsio's gzip reader (zlib/zcompress.c in the bundled sources), and the
// C allocator it grows its buffer with.
unsafe extern "C" {
    fn uncompress2mem_from_mem(
        inmemptr: *mut c_char,
        inmemsize: usize,
        buffptr: *mut *mut c_char,
        buffsize: *mut usize,
        mem_realloc: Option<unsafe extern "C" fn(*mut c_void, usize) -> *mut c_void>,
        filesize: *mut usize,
        status: *mut c_int,
    ) -> c_int;
    fn malloc(size: usize) -> *mut c_void;
    fn realloc(p: *mut c_void, size: usize) -> *mut c_void;
    fn free(p: *mut c_void);
}

thread_local! {
    /// The most bytes [`gunzip`] lets cfitsio's buffer grow to.
    static GUNZIP_CAP: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// cfitsio's realloc for [`gunzip`], refusing to grow past the cap (it
/// frees the buffer then, which cfitsio no longer refers to once it gets
/// NULL back).
unsafe extern "C" fn capped_realloc(p: *mut c_void, size: usize) -> *mut c_void {
    if size > GUNZIP_CAP.with(|c| c.get()) {
        // SAFETY: `p` came from malloc/realloc below.
        unsafe { free(p) };
        return ptr::null_mut();
    }
    // SAFETY: `p` came from malloc/realloc.
    unsafe { realloc(p, size) }
}

/// Unpacks a gzipped file in memory with cfitsio's own zlib, to at most
/// `cap` bytes; `Ok(None)` when it would unpack to more.
pub(super) fn gunzip(packed: &[u8], cap: usize) -> RawResult<Option<Vec<u8>>> {
    // The gzip trailer's ISIZE (RFC 1952 §2.3.1) is the unpacked size
    // modulo 2^32: a first guess for the buffer, never trusted.
    let guess = packed
        .len()
        .checked_sub(4)
        .and_then(|n| packed.get(n..))
        .map(|t| u32::from_le_bytes([t[0], t[1], t[2], t[3]]) as usize)
        .unwrap_or(0)
        .clamp(28_800, cap.max(28_800));
    // SAFETY: a plain allocation, freed below or by capped_realloc.
    let mut buf = unsafe { malloc(guess) } as *mut c_char;
    if buf.is_null() {
        return Err(RawError {
            status: 113,
            text: format!("cannot allocate {guess} bytes"),
        });
    }
    let mut size = guess;
    let mut used = 0usize;
    let mut status = 0;
    GUNZIP_CAP.with(|c| c.set(cap));
    // SAFETY: cfitsio only reads `packed` (the pointer is not written
    // through), and grows `buf` only through capped_realloc.
    unsafe {
        uncompress2mem_from_mem(
            packed.as_ptr() as *mut c_char,
            packed.len(),
            &mut buf,
            &mut size,
            Some(capped_realloc),
            &mut used,
            &mut status,
        )
    };
    if buf.is_null() {
        return Ok(None); // refused by capped_realloc, which freed it
    }
    let out = if status == 0 && used > cap {
        // SAFETY: the buffer is ours again.
        unsafe { free(buf as *mut c_void) };
        return Ok(None);
    } else if status == 0 && used <= size {
        // SAFETY: cfitsio wrote `used` bytes into the buffer of `size`.
        Some(unsafe { std::slice::from_raw_parts(buf as *const u8, used) }.to_vec())
    } else {
        None
    };
    // SAFETY: the buffer is ours again.
    unsafe { free(buf as *mut c_void) };
    match out {
        Some(v) => Ok(Some(v)),
        None => Err(RawError {
            status,
            text: "the gzip stream is corrupt".into(),
        }),
    }
}

// SAFETY: the bundled cfitsio is built reentrant; a handle is used by one
// thread at a time (it is not Sync), so moving it between threads is fine.
unsafe impl Send for Handle {}

impl Handle {
    /// Opens an existing file read-only. `path` is given to cfitsio as is.
    pub fn open_readonly(path: &str) -> RawResult<Self> {
        let c = cstring(path)?;
        let mut ptr = ptr::null_mut();
        let mut status = 0;
        // SAFETY: valid C string and out-pointers.
        unsafe { sys::ffopen(&mut ptr, c.as_ptr(), 0, &mut status) };
        opened(ptr, status)?;
        Ok(Self { ptr, _mem: None })
    }

    /// Opens the bytes of a FITS file held in memory, read-only.
    pub fn open_memory(name: &str, data: Vec<u8>) -> RawResult<Self> {
        let c = cstring(name)?;
        let mut mem = Box::new(MemFile {
            ptr: data.as_ptr() as *mut c_void,
            size: data.len(),
            _data: data,
        });
        let mut ptr = ptr::null_mut();
        let mut status = 0;
        // SAFETY: `mem` lives in the handle, at a fixed address, as long as
        // the file is open; read-only mode never writes to or grows the
        // buffer (no realloc function given).
        unsafe {
            sys::ffomem(
                &mut ptr,
                c.as_ptr(),
                0,
                &mut mem.ptr,
                &mut mem.size,
                0,
                None,
                &mut status,
            )
        };
        opened(ptr, status)?;
        Ok(Self {
            ptr,
            _mem: Some(mem),
        })
    }

    /// Creates a new, empty file, replacing an existing one (cfitsio's `!`).
    pub fn create(path: &str) -> RawResult<Self> {
        let c = cstring(&format!("!{path}"))?;
        let mut ptr = ptr::null_mut();
        let mut status = 0;
        // SAFETY: valid C string and out-pointers.
        unsafe { sys::ffinit(&mut ptr, c.as_ptr(), &mut status) };
        check(status)?;
        if ptr.is_null() {
            return Err(RawError {
                status: 0,
                text: "cfitsio returned no file".into(),
            });
        }
        Ok(Self { ptr, _mem: None })
    }

    /// Flushes and closes the file, reporting any error.
    pub fn close(mut self) -> RawResult<()> {
        let mut status = 0;
        // SAFETY: ptr is a live fitsfile; it is nulled so Drop does nothing.
        unsafe { sys::ffclos(self.ptr, &mut status) };
        self.ptr = ptr::null_mut();
        check(status)
    }

    /// Moves to HDU `hdu` (0-based, 0 = primary) and returns its type
    /// ([`IMAGE_HDU`] also for tile-compressed images).
    pub fn move_to(&mut self, hdu: usize) -> RawResult<i32> {
        let mut kind: c_int = 0;
        let mut status = 0;
        let num = c_int::try_from(hdu + 1).map_err(|_| RawError {
            status: 0,
            text: format!("HDU number {hdu} out of range"),
        })?;
        // SAFETY: live handle, valid out-pointers.
        unsafe { sys::ffmahd(self.ptr, num, &mut kind, &mut status) };
        check(status)?;
        Ok(kind)
    }

    /// BITPIX and axis lengths of the current image HDU, in FITS order
    /// (NAXIS1 = x first).
    pub fn image_param(&mut self) -> RawResult<(i32, Vec<i64>)> {
        let mut bitpix: c_int = 0;
        let mut naxis: c_int = 0;
        let mut naxes = [0 as sys::LONGLONG; 9];
        let mut status = 0;
        // SAFETY: naxes has room for the 9 axes asked for.
        unsafe {
            sys::ffgiprll(
                self.ptr,
                naxes.len() as c_int,
                &mut bitpix,
                &mut naxis,
                naxes.as_mut_ptr(),
                &mut status,
            )
        };
        check(status)?;
        let n = (naxis.max(0) as usize).min(naxes.len());
        Ok((bitpix, naxes[..n].to_vec()))
    }

    /// Reads `n` pixels from 1-based element `first` of the current image as
    /// f32, BZERO/BSCALE applied; undefined (BLANK) pixels become NaN.
    pub fn read_f32(&mut self, first: u64, n: usize) -> RawResult<Vec<f32>> {
        let mut out = vec![0f32; n];
        let mut nul = f32::NAN;
        let mut anynul: c_int = 0;
        let mut status = 0;
        // SAFETY: `out` holds `n` floats, the element type asked for.
        unsafe {
            sys::ffgpv(
                self.ptr,
                TFLOAT,
                first as sys::LONGLONG,
                n as sys::LONGLONG,
                &mut nul as *mut f32 as *mut c_void,
                out.as_mut_ptr() as *mut c_void,
                &mut anynul,
                &mut status,
            )
        };
        check(status)?;
        Ok(out)
    }

    /// Sets the scaling cfitsio applies to the current HDU's pixels
    /// (its BSCALE/BZERO until moved again).
    pub fn set_scaling(&mut self, scale: f64, zero: f64) -> RawResult<()> {
        let mut status = 0;
        // SAFETY: live handle.
        unsafe { sys::ffpscl(self.ptr, scale, zero, &mut status) };
        check(status)
    }

    /// All keyword cards of the current header, in order.
    pub fn cards(&mut self) -> RawResult<Vec<Card>> {
        let mut nexist: c_int = 0;
        let mut nmore: c_int = 0;
        let mut status = 0;
        // SAFETY: live handle, valid out-pointers.
        unsafe { sys::ffghsp(self.ptr, &mut nexist, &mut nmore, &mut status) };
        check(status)?;
        let mut cards = Vec::with_capacity(nexist.max(0) as usize);
        for k in 1..=nexist {
            let mut name = [0 as c_char; 80];
            let mut value = [0 as c_char; 80];
            let mut comment = [0 as c_char; 80];
            // SAFETY: buffers are FLEN_KEYWORD/FLEN_VALUE/FLEN_COMMENT long.
            unsafe {
                sys::ffgkyn(
                    self.ptr,
                    k,
                    name.as_mut_ptr(),
                    value.as_mut_ptr(),
                    comment.as_mut_ptr(),
                    &mut status,
                )
            };
            check(status)?;
            cards.push(Card {
                name: c_buf_to_string(&name),
                value: c_buf_to_string(&value).trim().to_string(),
                comment: c_buf_to_string(&comment),
            });
        }
        Ok(cards)
    }

    /// Sets the tile compression for the images created next: `ctype` 0
    /// for none; `lossless_float` asks for unquantized floats (GZIP only).
    pub fn set_compression(&mut self, ctype: i32, lossless_float: bool) -> RawResult<()> {
        let mut status = 0;
        // SAFETY: live handle.
        unsafe { sys::fits_set_compression_type(self.ptr, ctype, &mut status) };
        check(status)?;
        if lossless_float {
            // A quantize level of 0 means "do not quantize" (NO_QUANTIZE).
            // SAFETY: live handle.
            unsafe { sys::fits_set_quantize_level(self.ptr, 0.0, &mut status) };
            check(status)?;
        }
        Ok(())
    }

    /// Appends an image HDU (the primary if the file is empty). `dims` in
    /// FITS order, x first; empty for a header-only HDU.
    pub fn create_image(&mut self, bitpix: i32, dims: &[usize]) -> RawResult<()> {
        let mut naxes: Vec<sys::LONGLONG> = dims.iter().map(|&d| d as sys::LONGLONG).collect();
        let mut status = 0;
        // SAFETY: naxes holds dims.len() axis lengths.
        unsafe {
            sys::ffcrimll(
                self.ptr,
                bitpix,
                dims.len() as c_int,
                naxes.as_mut_ptr(),
                &mut status,
            )
        };
        check(status)
    }

    /// Writes f32 pixels from element 1 of the current image.
    pub fn write_f32(&mut self, data: &[f32]) -> RawResult<()> {
        let mut status = 0;
        // SAFETY: cfitsio only reads `data.len()` floats from the pointer.
        unsafe {
            sys::ffppr(
                self.ptr,
                TFLOAT,
                1,
                data.len() as sys::LONGLONG,
                data.as_ptr() as *mut c_void,
                &mut status,
            )
        };
        check(status)
    }

    /// Writes u16 pixels from element 1 of the current image.
    pub fn write_u16(&mut self, data: &[u16]) -> RawResult<()> {
        let mut status = 0;
        // SAFETY: cfitsio only reads `data.len()` u16 values from the pointer.
        unsafe {
            sys::ffppr(
                self.ptr,
                TUSHORT,
                1,
                data.len() as sys::LONGLONG,
                data.as_ptr() as *mut c_void,
                &mut status,
            )
        };
        check(status)
    }

    /// Sets a string key, replacing the first card of that name if any
    /// (EXTNAME, which cfitsio writes itself on compressed images).
    pub fn update_str(&mut self, name: &str, v: &str, comment: &str) -> RawResult<()> {
        let (n, s, c) = (cstring(name)?, cstring(v)?, cstring(comment)?);
        let mut status = 0;
        // SAFETY: valid C strings.
        unsafe { sys::ffukys(self.ptr, n.as_ptr(), s.as_ptr(), c.as_ptr(), &mut status) };
        check(status)
    }

    /// Appends a floating-point key, written with `digits` significant
    /// digits (17 always round-trips an f64).
    pub fn put_f64(&mut self, name: &str, v: f64, digits: i32, comment: &str) -> RawResult<()> {
        let (n, c) = (cstring(name)?, cstring(comment)?);
        let mut status = 0;
        // SAFETY: valid C strings; a negative `decim` selects %G format.
        unsafe { sys::ffpkyd(self.ptr, n.as_ptr(), v, -digits, c.as_ptr(), &mut status) };
        check(status)
    }

    /// Appends an integer key.
    pub fn put_i64(&mut self, name: &str, v: i64, comment: &str) -> RawResult<()> {
        let (n, c) = (cstring(name)?, cstring(comment)?);
        let mut status = 0;
        // SAFETY: valid C strings.
        unsafe { sys::ffpkyj(self.ptr, n.as_ptr(), v, c.as_ptr(), &mut status) };
        check(status)
    }

    /// Appends an unsigned integer key.
    pub fn put_u64(&mut self, name: &str, v: u64, comment: &str) -> RawResult<()> {
        let (n, c) = (cstring(name)?, cstring(comment)?);
        let mut status = 0;
        // SAFETY: valid C strings.
        unsafe { sys::ffpkyuj(self.ptr, n.as_ptr(), v, c.as_ptr(), &mut status) };
        check(status)
    }

    /// Appends a logical key.
    pub fn put_bool(&mut self, name: &str, v: bool, comment: &str) -> RawResult<()> {
        let (n, c) = (cstring(name)?, cstring(comment)?);
        let mut status = 0;
        // SAFETY: valid C strings.
        unsafe {
            sys::ffpkyl(
                self.ptr,
                n.as_ptr(),
                c_int::from(v),
                c.as_ptr(),
                &mut status,
            )
        };
        check(status)
    }

    /// Appends a string key (at most 68 characters after quote doubling).
    pub fn put_str(&mut self, name: &str, v: &str, comment: &str) -> RawResult<()> {
        let (n, s, c) = (cstring(name)?, cstring(v)?, cstring(comment)?);
        let mut status = 0;
        // SAFETY: valid C strings.
        unsafe { sys::ffpkys(self.ptr, n.as_ptr(), s.as_ptr(), c.as_ptr(), &mut status) };
        check(status)
    }
}

impl Drop for Handle {
    fn drop(&mut self) {
        if !self.ptr.is_null() {
            let mut status = 0;
            // SAFETY: ptr is a live fitsfile owned by this handle.
            unsafe { sys::ffclos(self.ptr, &mut status) };
            let _ = check(status);
        }
    }
}

/// cfitsio's version, e.g. "3.49", for messages and the README.
pub fn cfitsio_version() -> String {
    let mut v = 0f32;
    // SAFETY: ffvers only writes the float.
    unsafe { sys::ffvers(&mut v) };
    format!("{v:.2}")
}
