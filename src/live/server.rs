//! The TCP listener: accepts senders one after another and forwards their frames.

use super::protocol::{self, HEADER_LEN};
use crate::frame::Frame;
use crate::pipeline::channel::DropOldestSender;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;
use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream};

/// Errors that stop the live source.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// Binding the listening socket failed.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address asked for.
        addr: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The tokio runtime could not start.
    #[error("cannot start the network runtime: {0}")]
    Runtime(#[source] std::io::Error),
}

/// How long the rest of a frame may take once its first byte arrived: a sender that stalls
/// mid-frame is dropped rather than holding the listener (it serves one sender at a time).
pub const FRAME_STALL: Duration = Duration::from_secs(5);

/// How long a connected sender may stay silent between frames while another sender is
/// waiting before the listener serves the waiting one instead.
pub const IDLE_HANDOVER: Duration = Duration::from_secs(2);

/// Listens on `addr` until `stop` is set (or `max_frames` arrived), pushing every received
/// frame into `tx`. A sender that breaks the protocol or stalls mid-frame (see
/// [`FRAME_STALL`]) is logged, counted in `rejected` and dropped; one that sends nothing for
/// [`IDLE_HANDOVER`] while another is waiting gives way to it; the listener waits for the
/// next one. Returns the number of frames received.
pub fn serve(
    addr: &str,
    tx: DropOldestSender<(Frame, std::time::Instant)>,
    stop: &AtomicBool,
    max_frames: Option<usize>,
    rejected: &AtomicU64,
    on_bound: impl FnOnce(std::net::SocketAddr),
) -> Result<u64, LiveError> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(LiveError::Runtime)?;
    rt.block_on(async move {
        let listener = TcpListener::bind(addr)
            .await
            .map_err(|source| LiveError::Bind {
                addr: addr.to_string(),
                source,
            })?;
        if let Ok(a) = listener.local_addr() {
            on_bound(a);
        }
        let mut received = 0u64;
        // A sender that connected while another was idle, served next.
        let mut waiting: Option<(TcpStream, std::net::SocketAddr)> = None;
        while !stop.load(Ordering::Relaxed) && max_frames.is_none_or(|m| received < m as u64) {
            let (stream, peer) = match waiting.take() {
                Some(next) => next,
                None => {
                    let accepted =
                        tokio::time::timeout(Duration::from_millis(100), listener.accept()).await;
                    let Ok(Ok(next)) = accepted else {
                        continue;
                    };
                    next
                }
            };
            tracing::info!("live: sender connected from {peer}");
            let peer = peer.to_string();
            let before = received;
            let served =
                read_frames(stream, &peer, &tx, &listener, stop, max_frames, &mut received).await;
            match served {
                Ok(Some(next)) => {
                    tracing::warn!(
                        "live: {peer} sent nothing for {} s while another sender waited: serving that one",
                        IDLE_HANDOVER.as_secs()
                    );
                    waiting = Some(next);
                }
                Ok(None) => tracing::info!(
                    "live: {peer} disconnected after {} frames",
                    received - before
                ),
                Err(e) => {
                    rejected.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(
                        "live: dropping {peer} after {} good frames: {e}",
                        received - before
                    );
                }
            }
        }
        Ok(received)
    })
}

/// Reads `stream`'s frames into `tx` until it closes (`Ok(None)`), breaks the protocol
/// (`Err`), or has sent nothing for [`IDLE_HANDOVER`] while another sender is waiting on
/// `listener` (`Ok(Some(that sender))`).
async fn read_frames(
    mut stream: TcpStream,
    peer: &str,
    tx: &DropOldestSender<(Frame, std::time::Instant)>,
    listener: &TcpListener,
    stop: &AtomicBool,
    max_frames: Option<usize>,
    received: &mut u64,
) -> Result<Option<(TcpStream, std::net::SocketAddr)>, String> {
    let mut header = [0u8; HEADER_LEN];
    let mut payload = Vec::new();
    // This sender's frames, for the messages (the listener's count runs across senders).
    let mut n = 0u64;
    let mut idle_since = std::time::Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) || max_frames.is_some_and(|m| *received >= m as u64) {
            return Ok(None);
        }
        // Poll with a timeout so a silent sender does not block Ctrl-C.
        match tokio::time::timeout(
            Duration::from_millis(200),
            stream.read_exact(&mut header[..1]),
        )
        .await
        {
            Err(_) => {
                // Idle: a sender that has gone quiet gives way to one that is waiting.
                if idle_since.elapsed() >= IDLE_HANDOVER {
                    if let Ok(Ok(next)) =
                        tokio::time::timeout(Duration::from_millis(1), listener.accept()).await
                    {
                        return Ok(Some(next));
                    }
                }
                continue;
            }
            Ok(Err(e)) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
            Ok(Err(e)) => return Err(e.to_string()),
            Ok(Ok(_)) => {}
        }
        let stalled = |what: &str| {
            format!(
                "frame {n}: {what} stalled for {} s mid-frame",
                FRAME_STALL.as_secs()
            )
        };
        tokio::time::timeout(FRAME_STALL, stream.read_exact(&mut header[1..]))
            .await
            .map_err(|_| stalled("header"))?
            .map_err(|e| format!("frame {n}: truncated header: {e}"))?;
        let h = protocol::parse_header(&header).map_err(|e| format!("frame {n}: {e}"))?;
        payload.resize(h.payload_len(), 0);
        tokio::time::timeout(FRAME_STALL, stream.read_exact(&mut payload))
            .await
            .map_err(|_| stalled("payload"))?
            .map_err(|e| {
                format!(
                    "frame {n}: truncated payload ({} bytes expected): {e}",
                    payload.len()
                )
            })?;
        let frame = protocol::frame_from_payload(h, &payload, *received as usize, peer);
        *received += 1;
        n += 1;
        // Its arrival: when its last byte was read (end-to-end latency counts from here).
        if tx.send((frame, std::time::Instant::now())).is_err() {
            return Ok(None);
        }
        idle_since = std::time::Instant::now();
    }
}
