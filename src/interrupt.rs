//! Ctrl-C (SIGINT) and SIGTERM for the binary: every output is built in memory and written
//! at the end ([`crate::output`]), so an interruption before that writes nothing; the
//! process says so in one line on stderr and exits with 128 + the signal's number (130 for
//! SIGINT, 143 for SIGTERM: what a shell reports for a process killed by it). A signal that
//! arrives while an output is being written waits for the write to finish (no half-replaced
//! folder), then ends the process the same way.
//!
//! Only [`install`] (called by [`crate::cli::main`]) changes anything: a library user's
//! process keeps its own handling of the signals.

use std::path::Path;
use std::sync::atomic::{AtomicI32, AtomicUsize, Ordering};

/// The exit code of a command interrupted by Ctrl-C (SIGINT).
pub const EXIT_CODE: u8 = 130;

/// The exit code of a command ended by SIGTERM.
pub const EXIT_CODE_TERM: u8 = 143;

/// Writes in progress ([`critical`] nesting depth).
static WRITING: AtomicUsize = AtomicUsize::new(0);
/// The signal that arrived during a write (0: none).
static PENDING: AtomicI32 = AtomicI32::new(0);

/// Installs the SIGINT and SIGTERM handler (Linux; elsewhere the default handling stays).
pub fn install() {
    #[cfg(target_os = "linux")]
    // SAFETY: a plain sigaction with a handler that only touches atomics and calls the
    // async-signal-safe write(2) and _exit(2).
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        let handler: extern "C" fn(libc::c_int) = on_signal;
        sa.sa_sigaction = handler as *const () as libc::sighandler_t;
        libc::sigemptyset(&mut sa.sa_mask);
        sa.sa_flags = libc::SA_RESTART;
        libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
    }
}

/// What the process says and its exit code when `signal` ends it.
#[cfg(target_os = "linux")]
fn ending(signal: libc::c_int) -> (&'static str, u8) {
    if signal == libc::SIGTERM {
        ("terminated", EXIT_CODE_TERM)
    } else {
        ("interrupted", EXIT_CODE)
    }
}

#[cfg(target_os = "linux")]
extern "C" fn on_signal(signal: libc::c_int) {
    if WRITING.load(Ordering::SeqCst) > 0 {
        PENDING.store(signal, Ordering::SeqCst);
        return;
    }
    let msg: &[u8] = if signal == libc::SIGTERM {
        b"terminated: nothing written\n"
    } else {
        b"interrupted: nothing written\n"
    };
    let (_, code) = ending(signal);
    // SAFETY: write(2) and _exit(2) are async-signal-safe.
    unsafe {
        libc::write(2, msg.as_ptr().cast(), msg.len());
        libc::_exit(code as libc::c_int);
    }
}

/// Runs `write` (the writing of the output `what`) with SIGINT and SIGTERM held off: a
/// signal during it ends the process only once it has finished, with a line saying what
/// was written.
pub fn critical<T>(what: &Path, write: impl FnOnce() -> T) -> T {
    WRITING.fetch_add(1, Ordering::SeqCst);
    let out = write();
    let pending = PENDING.load(Ordering::SeqCst);
    if WRITING.fetch_sub(1, Ordering::SeqCst) == 1 && pending != 0 {
        #[cfg(target_os = "linux")]
        let (word, code) = ending(pending);
        #[cfg(not(target_os = "linux"))]
        let (word, code) = ("interrupted", EXIT_CODE);
        eprintln!("{word}: {} was written in full; nothing after it", what.display());
        std::process::exit(code.into());
    }
    out
}
