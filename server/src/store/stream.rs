//! Large blobs out of the store in chunks: a live run's recording (up to the recording limit,
//! hundreds of MB) is streamed to its client one chunk at a time, each chunk read by SQLite's
//! incremental blob I/O on a reader, on tokio's blocking pool. No chunk read holds a reader or
//! a blocking thread while the client is slow to take it, so slow downloads cannot starve the
//! store, and the server holds at most one chunk per download in memory.

use super::{Store, StoreError};
use rusqlite::{DatabaseName, OptionalExtension};
use std::sync::Arc;

/// The bytes of one read.
pub const CHUNK: usize = 1 << 20;

/// A blob's chunks, in order, as a stream of the body of a response.
pub struct BlobChunks {
    /// Its length, bytes.
    pub len: u64,
    /// The chunks; an error if the blob changed or went while it was read.
    pub chunks: futures_util::stream::BoxStream<'static, Result<bytes::Bytes, StoreError>>,
}

impl Store {
    /// The length of run `run_id`'s recording and when it was stored, if it has one.
    pub fn recording_head(&self, run_id: u64) -> Result<Option<(u64, String)>, StoreError> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT length(mcap), created FROM recordings WHERE run_id = ?1",
                [run_id as i64],
                |r| Ok((r.get::<_, i64>(0)? as u64, r.get(1)?)),
            )
            .optional()?)
        })
    }

    /// Up to `max` bytes of run `run_id`'s recording from `offset`; fails if it is no longer
    /// the one of `head` (its length and the second it was stored: deleted or replaced while it
    /// was downloaded; only a replacement of the same length stored within the same second as
    /// the one downloaded would pass, and a run id is used again only after a restart).
    pub fn recording_chunk(
        &self,
        run_id: u64,
        head: &(u64, String),
        offset: u64,
        max: usize,
    ) -> Result<Vec<u8>, StoreError> {
        let len = head.0;
        self.read(|c| {
            // One read transaction: the row's time and its blob are of the same version.
            let tx = c.unchecked_transaction()?;
            let created: Option<String> = tx
                .query_row(
                    "SELECT created FROM recordings WHERE run_id = ?1",
                    [run_id as i64],
                    |r| r.get(0),
                )
                .optional()?;
            if created.as_ref() != Some(&head.1) {
                return Err(StoreError::Changed(run_id));
            }
            let blob = tx
                .blob_open(
                    DatabaseName::Main,
                    "recordings",
                    "mcap",
                    run_id as i64,
                    true,
                )
                .map_err(|_| StoreError::Changed(run_id))?;
            if blob.len() as u64 != len {
                return Err(StoreError::Changed(run_id));
            }
            let n = (len - offset.min(len)).min(max as u64) as usize;
            let mut buf = vec![0; n];
            blob.read_at_exact(&mut buf, offset as usize)
                .map_err(|_| StoreError::Changed(run_id))?;
            Ok(buf)
        })
    }

    /// Run `run_id`'s recording as chunks, or None if it has none.
    pub async fn recording_stream(
        self: &Arc<Self>,
        run_id: u64,
    ) -> Result<Option<BlobChunks>, StoreError> {
        let Some(head) = self.call(move |s| s.recording_head(run_id)).await? else {
            return Ok(None);
        };
        let len = head.0;
        let head = Arc::new(head);
        let store = self.clone();
        let chunks = futures_util::stream::try_unfold(0u64, move |offset| {
            let store = store.clone();
            let head = head.clone();
            async move {
                if offset >= len {
                    return Ok(None);
                }
                let buf = store
                    .call(move |s| s.recording_chunk(run_id, &head, offset, CHUNK))
                    .await?;
                let next = offset + buf.len() as u64;
                Ok(Some((bytes::Bytes::from(buf), next)))
            }
        });
        Ok(Some(BlobChunks {
            len,
            chunks: Box::pin(chunks),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::StreamExt;

    fn scratch(name: &str) -> (std::path::PathBuf, Arc<Store>) {
        let dir = std::env::temp_dir().join(format!("lc-stream-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let store = Arc::new(Store::open(&dir.join("t.sqlite")).unwrap());
        (dir, store)
    }

    /// Bytes no two chunks share, so a chunk out of place shows.
    fn file(n: usize) -> Vec<u8> {
        (0..n).map(|i| (i * 7 + i / 4093) as u8).collect()
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_recording_streams_in_chunks_as_it_was_stored() {
        let (dir, store) = scratch("whole");
        let mcap = file(2 * CHUNK + 12_345);
        store.save_recording(7, "paper", &mcap).unwrap();
        let blob = store.recording_stream(7).await.unwrap().unwrap();
        assert_eq!(blob.len, mcap.len() as u64);
        let chunks: Vec<_> = blob.chunks.collect().await;
        assert_eq!(chunks.len(), 3, "a chunk is {CHUNK} bytes");
        let got: Vec<u8> = chunks
            .into_iter()
            .flat_map(|c| c.unwrap().to_vec())
            .collect();
        assert!(
            got == mcap,
            "the streamed bytes differ from the stored ones"
        );
        assert!(store.recording_stream(8).await.unwrap().is_none());
        let empty = {
            store.save_recording(9, "paper", &[]).unwrap();
            store.recording_stream(9).await.unwrap().unwrap()
        };
        assert_eq!(empty.len, 0);
        assert_eq!(empty.chunks.collect::<Vec<_>>().await.len(), 0);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_recording_deleted_or_replaced_mid_download_cuts_the_stream() {
        let (dir, store) = scratch("cut");
        store.save_recording(3, "paper", &file(3 * CHUNK)).unwrap();
        let mut blob = store.recording_stream(3).await.unwrap().unwrap();
        assert!(blob.chunks.next().await.unwrap().is_ok());
        store.save_recording(3, "paper", &file(CHUNK + 1)).unwrap();
        let e = blob.chunks.next().await.unwrap().unwrap_err();
        assert!(matches!(e, StoreError::Changed(3)), "{e}");
        let mut blob = store.recording_stream(3).await.unwrap().unwrap();
        assert!(blob.chunks.next().await.unwrap().is_ok());
        assert!(store.delete_recording(3).unwrap());
        let e = blob.chunks.next().await.unwrap().unwrap_err();
        assert!(matches!(e, StoreError::Changed(3)), "{e}");
        // Replaced by one of the same length (a run id used again after a restart): told
        // apart by the time it was stored (to the second).
        store.save_recording(4, "paper", &file(2 * CHUNK)).unwrap();
        let mut blob = store.recording_stream(4).await.unwrap().unwrap();
        assert!(blob.chunks.next().await.unwrap().is_ok());
        tokio::time::sleep(std::time::Duration::from_millis(1100)).await;
        store
            .save_recording(4, "other", &vec![1; 2 * CHUNK])
            .unwrap();
        let e = blob.chunks.next().await.unwrap().unwrap_err();
        assert!(matches!(e, StoreError::Changed(4)), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn reads_do_not_wait_for_the_writer() {
        let (dir, store) = scratch("readers");
        store.save_recording(1, "paper", &file(100)).unwrap();
        // The writer is held (a long commit); a read on another thread still answers, and
        // sees the last commit.
        let writing = store.writer.lock().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let s2 = store.clone();
        std::thread::spawn(move || {
            let _ = tx.send(s2.recordings().map(|r| r.len()));
        });
        let got = rx.recv_timeout(std::time::Duration::from_secs(20));
        drop(writing);
        assert_eq!(got.expect("the read waited for the writer").unwrap(), 1);
        let _ = std::fs::remove_dir_all(dir);
    }
}
