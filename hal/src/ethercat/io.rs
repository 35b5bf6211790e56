//! The master's frame I/O, on the thread that runs the master: [`FrameIo::block_on`]
//! runs one of ethercrab's bus operations to its end, sending the frames it queues and
//! handing it the frames that come back, with no other thread between the cycle and
//! the wire: it waits in poll(2) on the socket itself. (ethercrab's own `tx_rx_task` is
//! a second thread, and async-io's `block_on` hands the socket's readiness over from
//! its reactor thread whenever that thread holds the reactor: either way a frame cost
//! two more wake-ups, which on a controller of two cores was most of a cycle.) The
//! wake-ups that do come from elsewhere, ethercrab's PDU timeouts (async-io's timers),
//! arrive on an eventfd polled beside the socket.
//!
//! ethercrab's task ends at the first frame it cannot place (a reply that came after
//! its PDU timed out, say, even one to an earlier master process on the same wire);
//! this counts such a frame and goes on, so a late frame costs one PDU, not the bus.

use super::socket::RawSocket;
use cdhrm_shared::clock::monotonic_ns;
use ethercrab::{PduRx, PduTx};
use std::future::Future;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::pin::pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll, Wake, Waker};

/// Frames received that matched no PDU in flight.
pub static FOREIGN_FRAMES: AtomicU64 = AtomicU64::new(0);

/// A waker that makes an eventfd readable: what ends the I/O's poll(2) when a timer
/// fires or a frame is queued.
struct EventFd(OwnedFd);

impl EventFd {
    fn new() -> std::io::Result<Self> {
        // SAFETY: eventfd(2); the descriptor is owned at once.
        let raw = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if raw < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: a fresh descriptor nobody else owns.
        Ok(Self(unsafe { OwnedFd::from_raw_fd(raw) }))
    }

    fn clear(&self) {
        let mut count = 0u64;
        // SAFETY: an 8-byte read from our eventfd (non-blocking).
        unsafe { libc::read(self.0.as_raw_fd(), &mut count as *mut u64 as *mut libc::c_void, 8) };
    }
}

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

/// Start async-io's reactor thread (where ethercrab's PDU timeouts fire) from a thread
/// of the default scheduler on every CPU, so that it inherits those and not the real-time
/// cycle's: it wakes for every frame (each PDU's timer is registered with it), and at the
/// cycle's SCHED_FIFO priority on the cycle's core it took the core from the cycle each
/// time. Under SCHED_OTHER it runs when the cycle waits.
fn start_timer_thread() -> std::io::Result<()> {
    std::thread::Builder::new()
        .name("ethercat-timers".into())
        .spawn(|| {
            // SAFETY: a zeroed sched_param is valid (priority 0, SCHED_OTHER's); a zeroed
            // cpu_set_t is a valid empty set, filled with every CPU the kernel may have.
            unsafe {
                let param: libc::sched_param = std::mem::zeroed();
                libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
                let mut all: libc::cpu_set_t = std::mem::zeroed();
                for cpu in 0..libc::CPU_SETSIZE as usize {
                    libc::CPU_SET(cpu, &mut all);
                }
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &all);
            }
            // The first timer starts async-io's thread (once per process), from here.
            async_io::block_on(async_io::Timer::after(std::time::Duration::ZERO));
        })?
        .join()
        .map_err(|_| std::io::Error::other("async-io's thread did not start"))
}

pub struct FrameIo {
    socket: RawSocket,
    tx: PduTx<'static>,
    rx: PduRx<'static>,
    event: Arc<EventFd>,
    waker: Waker,
    buf: Vec<u8>,
    /// When the last frame was sent (ns, CLOCK_MONOTONIC), and each frame's round trip
    /// since the last operation began, from its send to its reply (ethercrab awaits one
    /// frame before it sends the next, so the last send is the reply's).
    sent_ns: u64,
    round_trips: Vec<u64>,
}

/// The frames one operation's round trips are kept for (a cycle of the largest arm is
/// two).
const ROUND_TRIPS_KEPT: usize = 8;

impl FrameIo {
    pub fn new(socket: RawSocket, tx: PduTx<'static>, rx: PduRx<'static>) -> std::io::Result<Self> {
        start_timer_thread()?;
        let event = Arc::new(EventFd::new()?);
        let waker = Waker::from(event.clone());
        Ok(Self {
            socket,
            tx,
            rx,
            event,
            waker,
            buf: vec![0; 1518],
            sent_ns: 0,
            round_trips: Vec::with_capacity(ROUND_TRIPS_KEPT),
        })
    }

    /// Run `operation` to its end on this thread, its frames sent and received here.
    pub fn block_on<T>(&mut self, operation: impl Future<Output = T>) -> T {
        let mut operation = pin!(operation);
        self.round_trips.clear();
        let waker = self.waker.clone();
        let mut cx = Context::from_waker(&waker);
        // Whether the socket can be waited on: once it fails (the link went down) it
        // would wake poll(2) at once, again and again, so until this operation ends
        // (its PDU's timeout says why) only the eventfd is.
        let mut socket_ok = true;
        loop {
            if let Poll::Ready(out) = operation.as_mut().poll(&mut cx) {
                return out;
            }
            self.tx.replace_waker(&waker);
            let sent = self.send_queued();
            let received = match self.receive_arrived() {
                Ok(any) => any,
                Err(_) => {
                    socket_ok = false;
                    false
                }
            };
            if !sent && !received {
                self.wait(socket_ok);
            }
        }
    }

    /// The round trip of each frame of the last operation (ns), in the order sent.
    pub fn round_trips(&self) -> &[u64] {
        &self.round_trips
    }

    /// Until a frame comes (the socket readable) or something wakes the operation.
    fn wait(&self, socket: bool) {
        let mut fds = [
            libc::pollfd { fd: self.event.0.as_raw_fd(), events: libc::POLLIN, revents: 0 },
            libc::pollfd { fd: self.socket.fd().as_raw_fd(), events: libc::POLLIN, revents: 0 },
        ];
        let count = if socket { 2 } else { 1 };
        // SAFETY: `count` pollfds. A timeout as a backstop: every wait has a PDU timer.
        unsafe { libc::poll(fds.as_mut_ptr(), count, 100) };
        if fds[0].revents & libc::POLLIN != 0 {
            self.event.clear();
        }
    }

    /// Send every frame ethercrab has queued; whether there was one.
    fn send_queued(&mut self) -> bool {
        let mut any = false;
        while let Some(frame) = self.tx.next_sendable_frame() {
            any = true;
            self.sent_ns = monotonic_ns();
            let socket = &self.socket;
            let sent = frame.send_blocking(|data| {
                socket.send(data).map(|()| data.len()).map_err(|_| ethercrab::error::Error::SendFrame)
            });
            // Not sent (the link is down, say): the PDU's timeout says so to its caller.
            if let Err(e) = sent {
                tracing::warn!("EtherCAT frame not sent: {e}");
            }
        }
        any
    }

    /// Hand ethercrab every frame that has come; whether there was one.
    fn receive_arrived(&mut self) -> std::io::Result<bool> {
        let mut any = false;
        loop {
            match self.socket.recv(&mut self.buf, std::time::Duration::ZERO) {
                Ok(Some(n)) => {
                    any = true;
                    if self.round_trips.len() < self.round_trips.capacity() {
                        self.round_trips.push(monotonic_ns().saturating_sub(self.sent_ns));
                    }
                    if self.rx.receive_frame(&self.buf[..n]).is_err() {
                        let total = FOREIGN_FRAMES.fetch_add(1, Ordering::Relaxed) + 1;
                        tracing::debug!(total, "an EtherCAT frame that matches no PDU in flight, dropped");
                    }
                }
                Ok(None) => return Ok(any),
                Err(e) => {
                    tracing::warn!("EtherCAT receive: {e}");
                    return Err(e);
                }
            }
        }
    }
}
