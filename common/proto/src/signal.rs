//! The stop signal of every long-running essg process: SIGTERM and SIGINT raise one shared
//! flag that the process's loop checks between units of work, and are delivered as a call
//! to every function registered with `on_stop` (an event loop turns it into its `Stop`
//! event instead of polling the flag).
//!
//! The handler only stores to an atomic and writes one byte to a pipe (both
//! async-signal-safe); a watcher thread blocked on the pipe's other end runs the
//! registered functions.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

type OnStop = Box<dyn Fn() + Send + Sync>;

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
static PIPE_WRITE: AtomicI32 = AtomicI32::new(-1);
static CALLBACKS: Mutex<Vec<OnStop>> = Mutex::new(Vec::new());

extern "C" fn on_signal(_: libc::c_int) {
    if let Some(f) = FLAG.get() {
        f.store(true, Ordering::SeqCst);
    }
    let fd = PIPE_WRITE.load(Ordering::SeqCst);
    if fd >= 0 {
        let b = 1u8;
        // SAFETY: write(2) on a valid pipe descriptor is async-signal-safe; a full pipe
        // (many signals at once) loses nothing, the flag is already set.
        unsafe {
            libc::write(fd, &b as *const u8 as *const libc::c_void, 1);
        }
    }
}

/// Starts the watcher thread once: every byte on the pipe runs the registered functions.
fn install() {
    static ONCE: OnceLock<()> = OnceLock::new();
    ONCE.get_or_init(|| {
        let mut fds = [-1i32; 2];
        // SAFETY: pipe(2) fills the two descriptors it is given.
        if unsafe { libc::pipe(fds.as_mut_ptr()) } == 0 {
            let read = fds[0];
            PIPE_WRITE.store(fds[1], Ordering::SeqCst);
            let _ = std::thread::Builder::new().name("stop-signal".into()).spawn(move || loop {
                let mut b = 0u8;
                // SAFETY: reading one byte into a local from the pipe's read end.
                let n = unsafe { libc::read(read, &mut b as *mut u8 as *mut libc::c_void, 1) };
                if n < 0 && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
                    continue;
                }
                if n <= 0 {
                    return;
                }
                for f in CALLBACKS.lock().unwrap_or_else(|p| p.into_inner()).iter() {
                    f();
                }
            });
        }
        // SAFETY: the handler only touches an atomic and writes to a pipe.
        unsafe {
            libc::signal(libc::SIGTERM, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
            libc::signal(libc::SIGINT, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
        }
    });
}

/// Raises the returned flag on SIGTERM and SIGINT (one flag per process).
pub fn stop_flag() -> Arc<AtomicBool> {
    let f = FLAG.get_or_init(|| Arc::new(AtomicBool::new(false))).clone();
    install();
    f
}

/// Runs `f` (on the watcher thread) at every SIGTERM or SIGINT from now on, and once at
/// once if one came already.
pub fn on_stop(f: impl Fn() + Send + Sync + 'static) {
    let flag = stop_flag();
    let mut cbs = CALLBACKS.lock().unwrap_or_else(|p| p.into_inner());
    if flag.load(Ordering::SeqCst) {
        f();
    }
    cbs.push(Box::new(f));
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_sigterm_raises_the_flag_and_reaches_every_registered_function() {
        let flag = stop_flag();
        let (tx, rx) = std::sync::mpsc::channel::<u8>();
        let tx2 = tx.clone();
        on_stop(move || {
            let _ = tx.send(1);
        });
        on_stop(move || {
            let _ = tx2.send(2);
        });
        // SAFETY: raising a signal this process handles.
        unsafe {
            libc::raise(libc::SIGTERM);
        }
        let mut got =
            vec![rx.recv_timeout(Duration::from_secs(5)).expect("first"), rx.recv_timeout(Duration::from_secs(5)).expect("second")];
        got.sort();
        assert_eq!(got, [1, 2]);
        assert!(flag.load(Ordering::SeqCst));
        // Registered after the signal: called at once.
        let (tx3, rx3) = std::sync::mpsc::channel::<u8>();
        on_stop(move || {
            let _ = tx3.send(3);
        });
        assert_eq!(rx3.recv_timeout(Duration::from_secs(1)).expect("late registration"), 3);
    }
}
