//! An in-process frame pair: ethercrab's frames passed straight through an emulated chain,
//! no network. The unit tests of the fieldbus run on it; `labconsole emulate --ethercat` runs
//! the same chain behind a raw socket instead.

use super::frame::Chain;
use ethercrab::{PduRx, PduTx};
use std::cell::RefCell;
use std::convert::Infallible;
use std::task::Poll;

/// Serves ethercrab's frames from `tx` through `chain` into `rx`, forever (drop it, or race
/// it against the MainDevice's work with `futures_lite::future::or`).
pub async fn serve(mut tx: PduTx<'_>, mut rx: PduRx<'_>, chain: &RefCell<Chain>) -> Infallible {
    let mut buf = Vec::with_capacity(1536);
    std::future::poll_fn(|cx| {
        tx.replace_waker(cx.waker());
        while let Some(frame) = tx.next_sendable_frame() {
            buf.clear();
            let sent = frame.send_blocking(|b| {
                buf.extend_from_slice(b);
                Ok(b.len())
            });
            if sent.is_ok() && chain.borrow_mut().process(&mut buf).is_ok() {
                // A frame ethercrab does not expect is its own error; the next call times out.
                let _ = rx.receive_frame(&buf);
            }
        }
        Poll::Pending
    })
    .await
}
