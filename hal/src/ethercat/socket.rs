//! A raw EtherCAT socket (AF_PACKET, EtherType 0x88A4) bound to one interface: the
//! master's frame I/O, and what the emulated drives hear the master on. Needs
//! CAP_NET_RAW.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

/// The EtherType of EtherCAT frames.
pub const ETHERTYPE: u16 = 0x88A4;

pub struct RawSocket {
    fd: OwnedFd,
    ifindex: i32,
}

/// Why the socket could not be opened, naming the interface and what to do.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error("EtherCAT interface {0}: no such network interface")]
    NoSuchInterface(String),
    #[error(
        "EtherCAT interface {0}: raw sockets need CAP_NET_RAW (run as root, or `setcap cap_net_raw+ep` on the binary)"
    )]
    NoPermission(String),
    #[error("EtherCAT interface {0}: {1}")]
    Os(String, io::Error),
}

impl RawSocket {
    pub fn open(interface: &str) -> Result<Self, OpenError> {
        let name = std::ffi::CString::new(interface).map_err(|_| OpenError::NoSuchInterface(interface.into()))?;
        // SAFETY: a C string that lives across the call.
        let ifindex = unsafe { libc::if_nametoindex(name.as_ptr()) } as i32;
        if ifindex == 0 {
            return Err(OpenError::NoSuchInterface(interface.into()));
        }
        let protocol = ETHERTYPE.to_be() as i32;
        // SAFETY: plain socket(2); the descriptor is owned at once.
        let raw = unsafe { libc::socket(libc::AF_PACKET, libc::SOCK_RAW | libc::SOCK_CLOEXEC, protocol) };
        if raw < 0 {
            let e = io::Error::last_os_error();
            return Err(match e.raw_os_error() {
                Some(libc::EPERM | libc::EACCES) => OpenError::NoPermission(interface.into()),
                _ => OpenError::Os(interface.into(), e),
            });
        }
        // SAFETY: `raw` is a fresh descriptor nobody else owns.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        // SAFETY: a zeroed sockaddr_ll is valid; the fields set are the bind's.
        let mut addr: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = protocol as u16;
        addr.sll_ifindex = ifindex;
        // SAFETY: addr is a sockaddr_ll of the size given.
        let bound = unsafe {
            libc::bind(
                fd.as_raw_fd(),
                &addr as *const libc::sockaddr_ll as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            )
        };
        if bound < 0 {
            return Err(OpenError::Os(interface.into(), io::Error::last_os_error()));
        }
        // Our own replies are not frames to answer (PACKET_IGNORE_OUTGOING, Linux 4.20).
        let one: libc::c_int = 1;
        // SAFETY: an int option of its size.
        unsafe {
            libc::setsockopt(
                fd.as_raw_fd(),
                libc::SOL_PACKET,
                23,
                &one as *const libc::c_int as *const libc::c_void,
                std::mem::size_of::<libc::c_int>() as u32,
            );
        }
        Ok(Self { fd, ifindex })
    }

    /// Wait up to `timeout` for a frame; its length in `buf`, or None on timeout.
    pub fn recv(&self, buf: &mut [u8], timeout: Duration) -> io::Result<Option<usize>> {
        let mut pfd = libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        // ppoll, not poll: poll's whole milliseconds made the drives' half-period wait
        // for their SYNC0 a whole period, and they ran one cycle in two.
        let timeout = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
        };
        // SAFETY: one pollfd, a valid timespec, no signal mask.
        let ready = unsafe { libc::ppoll(&mut pfd, 1, &timeout, std::ptr::null()) };
        if ready < 0 {
            let e = io::Error::last_os_error();
            return if e.kind() == io::ErrorKind::Interrupted { Ok(None) } else { Err(e) };
        }
        if ready == 0 {
            return Ok(None);
        }
        // SAFETY: buf is writable for its length.
        let n = unsafe { libc::recv(self.fd.as_raw_fd(), buf.as_mut_ptr() as *mut libc::c_void, buf.len(), 0) };
        if n < 0 {
            let e = io::Error::last_os_error();
            return if e.kind() == io::ErrorKind::Interrupted { Ok(None) } else { Err(e) };
        }
        Ok(Some(n as usize))
    }

    pub fn send(&self, frame: &[u8]) -> io::Result<()> {
        // SAFETY: frame is readable for its length.
        let n = unsafe { libc::send(self.fd.as_raw_fd(), frame.as_ptr() as *const libc::c_void, frame.len(), 0) };
        if n < 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }

    pub fn ifindex(&self) -> i32 {
        self.ifindex
    }

    pub fn fd(&self) -> std::os::fd::BorrowedFd<'_> {
        use std::os::fd::AsFd;
        self.fd.as_fd()
    }
}

impl std::os::fd::AsFd for RawSocket {
    fn as_fd(&self) -> std::os::fd::BorrowedFd<'_> {
        self.fd()
    }
}
