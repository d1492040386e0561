//! [`CanBus`] over a Linux SocketCAN interface (`can0` on the robot,
//! `vcan0` in tests), with the `socketcan` crate. Error frames are
//! enabled and come back as [`CanError`]s of kind `BusOff` or `BusError`;
//! a full transmit queue (ENOBUFS) as `QueueFull`.

use std::io;
use std::time::Duration;

use socketcan::{CanSocket, EmbeddedFrame, ExtendedId, Frame, Socket, SocketOptions, StandardId};

use crate::can::{CanBus, CanError, CanErrorKind, CanFrame};

/// An open SocketCAN interface.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
    iface: String,
}

fn io_kind(e: &io::Error) -> CanErrorKind {
    match e.raw_os_error() {
        // Linux errno values: ENOBUFS; ENODEV, ENXIO, ENETDOWN, EAFNOSUPPORT.
        Some(105) => CanErrorKind::QueueFull,
        Some(19 | 6 | 100 | 97) => CanErrorKind::NoDevice,
        _ if matches!(
            e.kind(),
            io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
        ) =>
        {
            CanErrorKind::Timeout
        }
        _ => CanErrorKind::Other,
    }
}

impl SocketCanBus {
    /// Open `iface` (say `can0`), with error frames reported.
    pub fn open(iface: &str) -> Result<Self, CanError> {
        let socket = CanSocket::open(iface).map_err(|e| {
            CanError::new(
                io_kind(&e),
                format!(
                    "cannot open CAN interface {iface}: {e} (is it up? `ip link set {iface} up type can bitrate 500000`, or `ip link add dev {iface} type vcan` for a virtual one)"
                ),
            )
        })?;
        socket.set_error_filter_accept_all().map_err(|e| {
            CanError::new(
                io_kind(&e),
                format!("{iface}: cannot enable error frames: {e}"),
            )
        })?;
        Ok(Self {
            socket,
            iface: iface.to_string(),
        })
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let f = if frame.is_extended() {
            ExtendedId::new(frame.id()).and_then(|id| socketcan::CanFrame::new(id, frame.data()))
        } else {
            StandardId::new(frame.id() as u16)
                .and_then(|id| socketcan::CanFrame::new(id, frame.data()))
        }
        .ok_or_else(|| {
            CanError::new(
                CanErrorKind::Other,
                format!("{frame:?} is not a valid frame"),
            )
        })?;
        self.socket.write_frame(&f).map_err(|e| {
            CanError::new(
                io_kind(&e),
                format!("{}: writing {frame:?}: {e}", self.iface),
            )
        })
    }

    fn receive(&mut self, timeout: Duration) -> Result<CanFrame, CanError> {
        let f = self
            .socket
            .read_frame_timeout(timeout)
            .map_err(|e| match io_kind(&e) {
                // A wait a signal interrupted (EINTR) received nothing either.
                _ if e.kind() == std::io::ErrorKind::Interrupted => {
                    CanError::new(CanErrorKind::Timeout, crate::can::NO_FRAME_IN_TIME)
                }
                CanErrorKind::Timeout => {
                    CanError::new(CanErrorKind::Timeout, crate::can::NO_FRAME_IN_TIME)
                }
                kind => CanError::new(kind, format!("{}: reading: {e}", self.iface)),
            })?;
        match f {
            socketcan::CanFrame::Data(d) => {
                let converted = if d.is_extended() {
                    CanFrame::new_extended(d.raw_id(), d.data())
                } else {
                    CanFrame::new(d.raw_id(), d.data())
                };
                converted.ok_or_else(|| CanError::new(CanErrorKind::Other, "a malformed frame"))
            }
            socketcan::CanFrame::Remote(r) => Err(CanError::new(
                CanErrorKind::Other,
                format!(
                    "{}: a remote frame of id {:#x}, which this protocol never sends",
                    self.iface,
                    r.raw_id()
                ),
            )),
            socketcan::CanFrame::Error(e) => {
                let error = e.into_error();
                let bus_off = error
                    .causes()
                    .any(|c| matches!(c, socketcan::errors::ErrorCause::BusOff));
                Err(CanError::new(
                    if bus_off {
                        CanErrorKind::BusOff
                    } else {
                        CanErrorKind::BusError
                    },
                    format!("{}: error frame: {error}", self.iface),
                ))
            }
        }
    }
}
