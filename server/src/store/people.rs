//! People and the audit trail in the store (schema 6): `users` holds each person's role and
//! the SHA-256 of their token, never the token; `audit` one row per mutation, sign-in, lease
//! change and refusal. Trials and recordings gain `by`, the person who ran them.

use super::{Store, StoreError};
use crate::doc::wire::people::{AuditEntry, PersonDoc, Role};
use rusqlite::types::{FromSql, FromSqlError, FromSqlResult, ToSql, ToSqlOutput, ValueRef};
use rusqlite::{params, OptionalExtension};

/// Schema 6.
pub(super) const TABLES: &str = "CREATE TABLE users (
        name TEXT PRIMARY KEY,
        role TEXT NOT NULL,
        token_sha256 BLOB NOT NULL UNIQUE,
        since TEXT NOT NULL
    );
    CREATE TABLE audit (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        at TEXT NOT NULL,
        at_unix REAL NOT NULL,
        who TEXT,
        role TEXT,
        from_addr TEXT,
        action TEXT NOT NULL,
        status INTEGER NOT NULL,
        detail TEXT NOT NULL
    );
    CREATE INDEX audit_by_time ON audit(at_unix);
    ALTER TABLE trials ADD COLUMN by TEXT;
    ALTER TABLE recordings ADD COLUMN by TEXT;";

impl ToSql for Role {
    fn to_sql(&self) -> rusqlite::Result<ToSqlOutput<'_>> {
        Ok(self.name().into())
    }
}

impl FromSql for Role {
    fn column_result(v: ValueRef<'_>) -> FromSqlResult<Self> {
        let name = v.as_str()?;
        Role::from_name(name)
            .ok_or_else(|| FromSqlError::Other(format!("unknown role `{name}`").into()))
    }
}

/// A person as the store keeps them.
#[derive(Debug, Clone, PartialEq)]
pub struct UserRow {
    /// The name.
    pub name: String,
    /// The role.
    pub role: Role,
    /// SHA-256 of their token.
    pub token_sha256: [u8; 32],
    /// When added or last rotated.
    pub since: String,
}

impl UserRow {
    /// The row as `users list` prints it.
    pub fn doc(&self) -> PersonDoc {
        PersonDoc {
            name: self.name.clone(),
            role: self.role,
            since: self.since.clone(),
        }
    }
}

/// An audit row to write.
#[derive(Debug, Clone, PartialEq)]
pub struct AuditRow {
    /// When, as seconds since the Unix epoch.
    pub at_unix: f64,
    /// Who (`None`: anonymous).
    pub who: Option<String>,
    /// Their role.
    pub role: Option<Role>,
    /// The client's address.
    pub from: Option<String>,
    /// The action's name.
    pub action: String,
    /// The answer's status.
    pub status: u16,
    /// The details.
    pub detail: String,
}

/// Which audit rows to read: newest first, older than `before` (a row id), at most `limit`.
#[derive(Debug, Clone, Default)]
pub struct AuditQuery {
    /// Only this person's rows.
    pub who: Option<String>,
    /// Only this action, or this family of actions (`lease` takes `lease.take`, ...).
    pub action: Option<String>,
    /// Only rows at or after this time (Unix seconds).
    pub since: Option<f64>,
    /// Only rows older than this id (the cursor).
    pub before: Option<i64>,
    /// At most this many.
    pub limit: usize,
}

fn rfc3339_ms(unix: f64) -> String {
    let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs_f64(unix.max(0.0));
    humantime::format_rfc3339_millis(t).to_string()
}

fn digest_of(blob: Vec<u8>) -> Result<[u8; 32], StoreError> {
    blob.try_into().map_err(|_| {
        StoreError::Sqlite(rusqlite::Error::InvalidColumnType(
            0,
            "token_sha256".into(),
            rusqlite::types::Type::Blob,
        ))
    })
}

impl Store {
    /// Adds a person; `false` when the name is taken (nothing changes).
    pub fn add_user(&self, name: &str, role: Role, token: &[u8; 32]) -> Result<bool, StoreError> {
        self.write(|c| {
            let n = c.execute(
                "INSERT OR IGNORE INTO users (name, role, token_sha256, since) VALUES (?1, ?2, ?3, ?4)",
                params![name, role, token.as_slice(), super::now()],
            )?;
            Ok(n == 1)
        })
    }

    /// Replaces a person's token; `false` when there is no such person.
    pub fn rotate_user(&self, name: &str, token: &[u8; 32]) -> Result<bool, StoreError> {
        self.write(|c| {
            let n = c.execute(
                "UPDATE users SET token_sha256 = ?2, since = ?3 WHERE name = ?1",
                params![name, token.as_slice(), super::now()],
            )?;
            Ok(n == 1)
        })
    }

    /// Removes a person; `false` when there is no such person.
    pub fn remove_user(&self, name: &str) -> Result<bool, StoreError> {
        self.write(|c| Ok(c.execute("DELETE FROM users WHERE name = ?1", params![name])? == 1))
    }

    /// Every person, by name.
    pub fn users(&self) -> Result<Vec<UserRow>, StoreError> {
        self.read(|c| {
            let mut st =
                c.prepare("SELECT name, role, token_sha256, since FROM users ORDER BY name")?;
            let rows = st.query_map([], |r| {
                Ok((
                    r.get::<_, String>(0)?,
                    r.get::<_, Role>(1)?,
                    r.get::<_, Vec<u8>>(2)?,
                    r.get::<_, String>(3)?,
                ))
            })?;
            let mut out = Vec::new();
            for row in rows {
                let (name, role, blob, since) = row?;
                out.push(UserRow {
                    name,
                    role,
                    token_sha256: digest_of(blob)?,
                    since,
                });
            }
            Ok(out)
        })
    }

    /// One person.
    pub fn user(&self, name: &str) -> Result<Option<UserRow>, StoreError> {
        Ok(self.users()?.into_iter().find(|u| u.name == name))
    }

    /// Appends a row to the audit trail; returns its id.
    pub fn audit(&self, row: &AuditRow) -> Result<i64, StoreError> {
        self.write(|c| {
            c.execute(
                "INSERT INTO audit (at, at_unix, who, role, from_addr, action, status, detail) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    rfc3339_ms(row.at_unix),
                    row.at_unix,
                    row.who,
                    row.role,
                    row.from,
                    row.action,
                    row.status,
                    row.detail
                ],
            )?;
            Ok(c.last_insert_rowid())
        })
    }

    /// Audit rows, newest first, as `q` asks.
    pub fn audit_rows(&self, q: &AuditQuery) -> Result<Vec<AuditEntry>, StoreError> {
        let family = q.action.as_ref().map(|a| format!("{a}.%"));
        self.read(|c| {
            let mut st = c.prepare(
                "SELECT id, at, who, role, from_addr, action, status, detail FROM audit \
                 WHERE (?1 IS NULL OR who = ?1) AND (?2 IS NULL OR action = ?2 OR action LIKE ?3) \
                 AND (?4 IS NULL OR at_unix >= ?4) AND (?5 IS NULL OR id < ?5) \
                 ORDER BY id DESC LIMIT ?6",
            )?;
            let rows = st.query_map(
                params![q.who, q.action, family, q.since, q.before, q.limit as i64],
                |r| {
                    Ok(AuditEntry {
                        id: r.get(0)?,
                        at: r.get(1)?,
                        who: r.get(2)?,
                        role: r.get(3)?,
                        from: r.get(4)?,
                        action: r.get(5)?,
                        status: r.get(6)?,
                        detail: r.get(7)?,
                    })
                },
            )?;
            Ok(rows.collect::<Result<_, _>>()?)
        })
    }

    /// Deletes the audit rows older than `before_unix`; returns how many.
    pub fn prune_audit(&self, before_unix: f64) -> Result<usize, StoreError> {
        self.write(|c| Ok(c.execute("DELETE FROM audit WHERE at_unix < ?1", params![before_unix])?))
    }

    /// Who ran a trial (`None`: nobody known, a console without people or an older trial).
    pub fn trial_by(&self, id: i64) -> Result<Option<String>, StoreError> {
        self.read(|c| {
            Ok(
                c.query_row("SELECT by FROM trials WHERE id = ?1", params![id], |r| {
                    r.get::<_, Option<String>>(0)
                })
                .optional()?
                .flatten(),
            )
        })
    }

    /// Records who ran a trial.
    pub fn set_trial_by(&self, id: i64, by: &str) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute("UPDATE trials SET by = ?2 WHERE id = ?1", params![id, by])?;
            Ok(())
        })
    }

    /// Records who ran a recorded live run.
    pub fn set_recording_by(&self, run_id: u64, by: &str) -> Result<(), StoreError> {
        self.write(|c| {
            c.execute(
                "UPDATE recordings SET by = ?2 WHERE run_id = ?1",
                params![run_id as i64, by],
            )?;
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn people_are_added_once_rotated_and_removed() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(&dir.path().join("s.sqlite")).unwrap();
        assert!(s.add_user("ada", Role::Operator, &[1; 32]).unwrap());
        assert!(!s.add_user("ada", Role::Admin, &[2; 32]).unwrap());
        assert_eq!(s.user("ada").unwrap().unwrap().role, Role::Operator);
        assert!(s.rotate_user("ada", &[3; 32]).unwrap());
        assert_eq!(s.user("ada").unwrap().unwrap().token_sha256, [3; 32]);
        assert!(!s.rotate_user("ben", &[4; 32]).unwrap());
        assert!(s.remove_user("ada").unwrap());
        assert!(s.users().unwrap().is_empty());
    }

    #[test]
    fn the_audit_is_paged_newest_first_and_filtered() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(&dir.path().join("s.sqlite")).unwrap();
        for (i, (who, action)) in [
            ("ada", "gains"),
            ("ben", "lease.take"),
            ("ada", "lease.release"),
        ]
        .iter()
        .enumerate()
        {
            s.audit(&AuditRow {
                at_unix: 1000.0 + i as f64,
                who: Some(who.to_string()),
                role: Some(Role::Operator),
                from: Some("127.0.0.1".into()),
                action: action.to_string(),
                status: 200,
                detail: String::new(),
            })
            .unwrap();
        }
        let all = |q: AuditQuery| s.audit_rows(&AuditQuery { limit: 10, ..q }).unwrap();
        let ids: Vec<i64> = all(AuditQuery::default()).iter().map(|e| e.id).collect();
        assert_eq!(ids, [3, 2, 1]);
        assert_eq!(
            all(AuditQuery {
                who: Some("ada".into()),
                ..Default::default()
            })
            .len(),
            2
        );
        assert_eq!(
            all(AuditQuery {
                action: Some("lease".into()),
                ..Default::default()
            })
            .len(),
            2
        );
        assert_eq!(
            all(AuditQuery {
                before: Some(3),
                ..Default::default()
            })
            .len(),
            2
        );
        assert_eq!(
            all(AuditQuery {
                since: Some(1001.5),
                ..Default::default()
            })
            .len(),
            1
        );
        assert_eq!(s.prune_audit(1001.0).unwrap(), 1);
    }
}
