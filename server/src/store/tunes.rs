//! The tunings of `POST /api/tunes` in the store (schema 5): one row per tuning, its state and
//! its whole document (`TuneDoc` as JSON, result and trace included), rewritten when it starts
//! and when it ends. Ids are the store's, so they continue across restarts; on open, a tuning
//! that was queued or running when the server stopped is marked `failed` with that reason.

use super::{now, Store, StoreError};
use crate::doc::wire::tunes::TuneState;
use rusqlite::types::{FromSql, FromSqlError, FromSqlResult, ToSql, ToSqlOutput, ValueRef};
use rusqlite::{params, Connection, OptionalExtension};

/// Stored by its wire name; a name the console does not know is a corrupt row, an error.
impl ToSql for TuneState {
    fn to_sql(&self) -> rusqlite::Result<ToSqlOutput<'_>> {
        Ok(self.name().into())
    }
}

impl FromSql for TuneState {
    fn column_result(v: ValueRef<'_>) -> FromSqlResult<Self> {
        let name = v.as_str()?;
        TuneState::from_name(name)
            .ok_or_else(|| FromSqlError::Other(format!("unknown tuning state `{name}`").into()))
    }
}

/// Schema 5.
pub(super) const TABLE: &str = "CREATE TABLE tunes (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        created TEXT NOT NULL,
        rig TEXT NOT NULL,
        state TEXT NOT NULL,
        doc TEXT NOT NULL
    );";

/// Marks the tunings the last server left queued or running as failed; returns how many.
pub(super) fn abort_unfinished(c: &Connection) -> Result<usize, StoreError> {
    Ok(c.execute(
        "UPDATE tunes SET doc = CASE WHEN json_valid(doc) THEN json_set(doc, '$.state', \
         'failed', '$.error', 'the server stopped while the tuning was ' || state) ELSE doc END, \
         state = 'failed' WHERE state IN ('queued', 'running')",
        [],
    )?)
}

impl Store {
    /// Stores a new tuning of `rig`; `doc(id)` makes its document once the id is known (the
    /// row and its document are written in one transaction). Returns the id.
    pub fn insert_tune(
        &self,
        rig: &str,
        state: TuneState,
        doc: impl FnOnce(i64) -> String,
    ) -> Result<i64, StoreError> {
        self.write(|c| {
            let tx = c.unchecked_transaction()?;
            tx.execute(
                "INSERT INTO tunes (created, rig, state, doc) VALUES (?1, ?2, ?3, '{}')",
                params![now(), rig, state],
            )?;
            let id = tx.last_insert_rowid();
            tx.execute(
                "UPDATE tunes SET doc = ?2 WHERE id = ?1",
                params![id, doc(id)],
            )?;
            tx.commit()?;
            Ok(id)
        })
    }

    /// Rewrites a tuning's state and document.
    pub fn update_tune(&self, id: i64, state: TuneState, doc: &str) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "UPDATE tunes SET state = ?2, doc = ?3 WHERE id = ?1",
                params![id, state, doc],
            )?;
            Ok(())
        })
    }

    /// A tuning's state and document.
    pub fn tune(&self, id: i64) -> Result<Option<(TuneState, String)>, StoreError> {
        self.read(|c| {
            Ok(c.query_row(
                "SELECT state, doc FROM tunes WHERE id = ?1",
                params![id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()?)
        })
    }

    /// The ids and documents of the newest `limit` tunings, newest first.
    pub fn tunes(&self, limit: usize) -> Result<Vec<(i64, String)>, StoreError> {
        self.read(|c| {
            let mut st = c.prepare("SELECT id, doc FROM tunes ORDER BY id DESC LIMIT ?1")?;
            let rows = st.query_map(params![limit as i64], |r| Ok((r.get(0)?, r.get(1)?)))?;
            Ok(rows.collect::<Result<_, _>>()?)
        })
    }

    /// Deletes a tuning that is no longer queued or running (or, with `even_unfinished`, one
    /// whose row was left so); false if there is none such.
    pub fn delete_tune(&self, id: i64, even_unfinished: bool) -> Result<bool, StoreError> {
        self.write(|c| {
            Ok(c.execute(
                "DELETE FROM tunes WHERE id = ?1 AND (?2 OR state NOT IN ('queued', 'running'))",
                params![id, even_unfinished],
            )? > 0)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tuning_left_running_is_failed_on_open_and_ids_continue() {
        let dir = std::env::temp_dir().join(format!("lc-store-tunes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.sqlite");
        let s = Store::open(&path).unwrap();
        let doc = |state: &'static str| {
            move |id: i64| format!(r#"{{"id":{id},"state":"{state}","error":null}}"#)
        };
        let a = s
            .insert_tune("mapaman", TuneState::Done, doc("done"))
            .unwrap();
        let b = s
            .insert_tune("mapaman", TuneState::Running, doc("running"))
            .unwrap();
        assert!(
            !s.delete_tune(b, false).unwrap(),
            "an active tuning is kept"
        );
        drop(s);
        let s = Store::open(&path).unwrap();
        let (state, text) = s.tune(b).unwrap().unwrap();
        assert_eq!(state, TuneState::Failed);
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["state"], "failed");
        assert_eq!(v["id"], b);
        assert!(v["error"].as_str().unwrap().contains("was running"), "{v}");
        assert_eq!(s.tune(a).unwrap().unwrap().0, TuneState::Done);
        // A damaged document left running: the store still opens, the row is failed.
        let d = s
            .insert_tune("mapaman", TuneState::Running, |_| "{not json".into())
            .unwrap();
        drop(s);
        let s = Store::open(&path).unwrap();
        assert_eq!(
            s.tune(d).unwrap().unwrap(),
            (TuneState::Failed, "{not json".into())
        );
        let c = s
            .insert_tune("mapaman", TuneState::Queued, doc("queued"))
            .unwrap();
        assert!(c > b);
        assert_eq!(s.tunes(2).unwrap().len(), 2);
        assert_eq!(s.tunes(9).unwrap()[0].0, c);
        assert!(s.delete_tune(a, false).unwrap());
        assert!(s.tune(a).unwrap().is_none());
        drop(s);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
