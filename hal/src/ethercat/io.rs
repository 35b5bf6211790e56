//! The master's frame I/O: one thread that sends every frame ethercrab queues and hands
//! it every EtherCAT frame that comes back. ethercrab's own task ends at the first
//! frame it cannot place (a reply that came after its PDU timed out, say, even one to
//! an earlier master process on the same wire); this one counts such a frame and goes
//! on, so a late frame costs one PDU, not the bus.

use super::socket::RawSocket;
use ethercrab::{PduRx, PduTx};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::task::{Wake, Waker};

/// Frames received that matched no PDU in flight.
pub static FOREIGN_FRAMES: AtomicU64 = AtomicU64::new(0);

/// Wakes the I/O thread (an eventfd it polls beside the socket) when ethercrab has a
/// frame to send.
struct EventFd(OwnedFd);

impl Wake for EventFd {
    fn wake(self: Arc<Self>) {
        self.wake_by_ref();
    }

    fn wake_by_ref(self: &Arc<Self>) {
        let one = 1u64;
        // SAFETY: an 8-byte write to our eventfd.
        unsafe { libc::write(self.0.as_raw_fd(), &one as *const u64 as *const libc::c_void, 8) };
    }
}

/// Run the I/O until ethercrab asks it to stop (or the socket fails).
pub fn run(socket: RawSocket, mut tx: PduTx<'static>, mut rx: PduRx<'static>) -> std::io::Result<()> {
    // SAFETY: eventfd(2); the descriptor is owned at once.
    let raw = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
    if raw < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: a fresh descriptor nobody else owns.
    let event = Arc::new(EventFd(unsafe { OwnedFd::from_raw_fd(raw) }));
    let waker = Waker::from(event.clone());
    let mut buf = vec![0u8; 1518];
    loop {
        tx.replace_waker(&waker);
        while let Some(frame) = tx.next_sendable_frame() {
            let sent = frame.send_blocking(|data| {
                socket.send(data).map(|()| data.len()).map_err(|_| ethercrab::error::Error::SendFrame)
            });
            if let Err(e) = sent {
                tracing::warn!("EtherCAT frame not sent: {e}");
            }
        }
        if tx.should_exit() {
            return Ok(());
        }
        let mut fds = [
            libc::pollfd { fd: socket.fd().as_raw_fd(), events: libc::POLLIN, revents: 0 },
            libc::pollfd { fd: event.0.as_raw_fd(), events: libc::POLLIN, revents: 0 },
        ];
        // SAFETY: two pollfds.
        let ready = unsafe { libc::poll(fds.as_mut_ptr(), 2, 100) };
        if ready < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(e);
            }
            continue;
        }
        if fds[1].revents & libc::POLLIN != 0 {
            let mut count = 0u64;
            // SAFETY: an 8-byte read from our eventfd (non-blocking).
            unsafe { libc::read(event.0.as_raw_fd(), &mut count as *mut u64 as *mut libc::c_void, 8) };
        }
        if fds[0].revents & libc::POLLIN != 0 {
            // Drain what has come: each frame to ethercrab, a foreign one counted.
            while let Some(n) = socket.recv(&mut buf, std::time::Duration::ZERO)? {
                if rx.receive_frame(&buf[..n]).is_err() {
                    let total = FOREIGN_FRAMES.fetch_add(1, Ordering::Relaxed) + 1;
                    tracing::debug!(total, "an EtherCAT frame that matches no PDU in flight, dropped");
                }
            }
        }
    }
}
