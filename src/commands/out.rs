//! The one writer of a command's result on stdout. A reader that closes the
//! pipe early (`smfcouple headless | head -1`) has what it wanted: the
//! command then ends quietly with status 0, as ripgrep does, instead of
//! panicking in `println!`. Any other failure to write the result is an
//! error on stderr and status 1.

use std::io::Write;

/// Writes `args` to stdout (see [`outln!`](crate::outln) and
/// [`out!`](crate::out)).
pub fn write(args: std::fmt::Arguments<'_>) {
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_fmt(args).and_then(|()| stdout.flush()) {
        end(&e);
    }
}

/// Writes bytes to stdout, as [`write`] does.
pub fn write_bytes(bytes: &[u8]) {
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_all(bytes).and_then(|()| stdout.flush()) {
        end(&e);
    }
}

/// A note for the operator on stderr (a calibration's steps, a replay's
/// unreadable frames): not the result, so never on stdout. A closed or
/// failing stderr loses the note, never the command.
pub fn note(args: std::fmt::Arguments<'_>) {
    let _ = writeln!(std::io::stderr().lock(), "{args}");
}

/// A stdout writer for libraries that take `impl Write` (clap's generators).
pub struct Stdout;

impl Write for Stdout {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        write_bytes(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

fn end(e: &std::io::Error) -> ! {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        std::process::exit(0);
    }
    let _ = writeln!(std::io::stderr(), "smfcouple: cannot write the result: {e}");
    std::process::exit(1);
}

/// `println!` for a command's result, through [`write`].
#[macro_export]
macro_rules! outln {
    () => { $crate::commands::out::write(format_args!("\n")) };
    ($($arg:tt)*) => {
        $crate::commands::out::write(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprintln!` for a note to the operator, through [`note`].
#[macro_export]
macro_rules! noteln {
    ($($arg:tt)*) => { $crate::commands::out::note(format_args!($($arg)*)) };
}

/// `print!` for a command's result, through [`write`].
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => { $crate::commands::out::write(format_args!($($arg)*)) };
}
