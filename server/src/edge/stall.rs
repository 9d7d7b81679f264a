//! A connection's write deadline: a client that reads nothing of an answer for the timeout
//! has its connection closed. Sends that progress, however slowly, never time out; only a
//! write that stays blocked (the client's receive window full) does. Without it, a download
//! nobody reads held its producer thread, its buffers and its connection slot for as long as
//! the client kept the socket open.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::time::Sleep;

/// An I/O stream whose writes fail once blocked for `limit`.
pub struct Stall<I> {
    io: I,
    limit: Duration,
    blocked: Option<Pin<Box<Sleep>>>,
}

impl<I> Stall<I> {
    /// Wraps `io`.
    pub fn new(io: I, limit: Duration) -> Stall<I> {
        Stall {
            io,
            limit,
            blocked: None,
        }
    }

    /// The outcome of a write-side poll: progress clears the deadline; a blocked poll starts
    /// it (once) and fails when it passes.
    fn watch<T>(&mut self, cx: &mut Context<'_>, p: Poll<io::Result<T>>) -> Poll<io::Result<T>> {
        match p {
            Poll::Ready(r) => {
                self.blocked = None;
                Poll::Ready(r)
            }
            Poll::Pending => {
                let limit = self.limit;
                let deadline = self
                    .blocked
                    .get_or_insert_with(|| Box::pin(tokio::time::sleep(limit)));
                match deadline.as_mut().poll(cx) {
                    Poll::Ready(()) => Poll::Ready(Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        "the client read nothing of the answer for the write timeout",
                    ))),
                    Poll::Pending => Poll::Pending,
                }
            }
        }
    }
}

impl<I: AsyncRead + Unpin> AsyncRead for Stall<I> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl<I: AsyncWrite + Unpin> AsyncWrite for Stall<I> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let p = Pin::new(&mut self.io).poll_write(cx, buf);
        self.watch(cx, p)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        let p = Pin::new(&mut self.io).poll_write_vectored(cx, bufs);
        self.watch(cx, p)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let p = Pin::new(&mut self.io).poll_flush(cx);
        self.watch(cx, p)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let p = Pin::new(&mut self.io).poll_shutdown(cx);
        self.watch(cx, p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::AsyncWriteExt;

    #[tokio::test]
    async fn a_write_nobody_reads_times_out_and_a_read_one_does_not() {
        let (a, mut b) = tokio::io::duplex(1024);
        let mut w = Stall::new(a, Duration::from_millis(200));
        // Read: everything goes through.
        let reader = tokio::spawn(async move {
            let mut sink = vec![0u8; 1 << 16];
            let mut n = 0;
            while n < 100_000 {
                n += tokio::io::AsyncReadExt::read(&mut b, &mut sink)
                    .await
                    .unwrap();
            }
            b
        });
        w.write_all(&vec![7u8; 100_000]).await.unwrap();
        let _b = reader.await.unwrap();
        // Not read: the buffer fills and the write fails after the timeout.
        let e = w.write_all(&vec![7u8; 100_000]).await.unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);
    }
}
