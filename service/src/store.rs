//! Persistence: the object registry and the extraction journal, in SQLite
//! (`stiction.sqlite` under the state directory).
//!
//! Every change is one transaction: a new model's objects together, or one extraction with
//! its object marked taken. The database runs in WAL mode with `synchronous = FULL`, so a
//! committed record survives a crash of the daemon or the machine at any point. On restart
//! the daemon reads the registry back: ids continue after the highest ever given, and the
//! first model's objects take the ids of the registered objects (not taken out) they match.

use std::path::{Path, PathBuf};

use rusqlite::{Connection, params};
use stiction_shared::query::ObjectReport;

/// The database file's name in the state directory.
pub const FILE: &str = "stiction.sqlite";

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct StoreError {
    /// The database.
    pub path: PathBuf,
    /// What went wrong.
    pub reason: String,
}

/// The object registry as the first releases wrote it; [`Store::open`] adds the major
/// axis (`axx`, `axy`) to it.
const OBJECTS_TABLE: &str = "CREATE TABLE IF NOT EXISTS objects (
    id INTEGER PRIMARY KEY,
    first_model INTEGER NOT NULL,
    last_model INTEGER NOT NULL,
    cx REAL NOT NULL, cy REAL NOT NULL, cz REAL NOT NULL,
    ex REAL NOT NULL, ey REAL NOT NULL, ez REAL NOT NULL,
    mass_min REAL NOT NULL, mass REAL NOT NULL, mass_max REAL NOT NULL,
    extracted INTEGER NOT NULL DEFAULT 0
);";

/// A registered object.
#[derive(Debug, Clone, PartialEq)]
pub struct Registered {
    /// Its id.
    pub id: u64,
    /// Where it was last seen: its centre of mass, m.
    pub centre_of_mass: [f64; 3],
    /// Its extent, m.
    pub extent: [f64; 3],
    /// Its major horizontal axis, if recorded (registries from before it was kept have
    /// none).
    pub major_axis: Option<[f64; 2]>,
    /// Whether it was reported taken out.
    pub extracted: bool,
}

/// One reported extraction.
#[derive(Debug, Clone, PartialEq)]
pub struct Extraction {
    /// Its journal number (from 1).
    pub entry: u64,
    /// The object.
    pub object: u64,
    /// Whether it came out.
    pub succeeded: bool,
    /// The wrench measured at the wrist, if given: N and N·m, world frame.
    pub wrench: Option<[f64; 6]>,
    /// The breakaway force measured, if given: N, world frame.
    pub breakaway: Option<[f64; 3]>,
    /// The density scale it observed ([`crate::refine`]).
    pub density_observed: Option<f64>,
    /// The friction scale it observed.
    pub friction_observed: Option<f64>,
    /// The model it was reported against.
    pub model_version: u64,
    /// The mass the model gave it: lowest, expected, highest, kg.
    pub predicted_mass_kg: [f64; 3],
    /// The daemon's clock when it was recorded, Unix time, s.
    pub recorded_unix_s: f64,
}

/// The open database.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

impl Store {
    /// Opens (creating if needed) the store in `dir`.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        let path = dir.join(FILE);
        let fail = |e: rusqlite::Error| StoreError {
            path: path.clone(),
            reason: e.to_string(),
        };
        let conn = Connection::open(&path).map_err(fail)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(fail)?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(fail)?;
        conn.execute_batch(OBJECTS_TABLE).map_err(fail)?;
        conn.execute_batch(
            "CREATE TABLE IF NOT EXISTS journal (
                 entry INTEGER PRIMARY KEY AUTOINCREMENT,
                 object INTEGER NOT NULL,
                 succeeded INTEGER NOT NULL,
                 fx REAL, fy REAL, fz REAL, tx REAL, ty REAL, tz REAL,
                 model INTEGER NOT NULL,
                 mass_min REAL NOT NULL, mass REAL NOT NULL, mass_max REAL NOT NULL,
                 recorded REAL NOT NULL
             );
             CREATE TABLE IF NOT EXISTS measurements (
                 entry INTEGER PRIMARY KEY REFERENCES journal(entry),
                 bkx REAL, bky REAL, bkz REAL,
                 density_observed REAL,
                 friction_observed REAL
             );",
        )
        .map_err(fail)?;
        // Added after the first registries were written: the major axis.
        let has_axis = conn
            .prepare("SELECT 1 FROM pragma_table_info('objects') WHERE name = 'axx'")
            .and_then(|mut s| s.exists([]))
            .map_err(fail)?;
        if !has_axis {
            conn.execute_batch(
                "ALTER TABLE objects ADD COLUMN axx REAL; ALTER TABLE objects ADD COLUMN axy REAL;",
            )
            .map_err(fail)?;
        }
        Ok(Self { conn, path })
    }

    fn fail(&self, e: rusqlite::Error) -> StoreError {
        StoreError {
            path: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// Every registered object.
    pub fn registry(&self) -> Result<Vec<Registered>, StoreError> {
        let mut statement = self
            .conn
            .prepare(
                "SELECT id, cx, cy, cz, ex, ey, ez, extracted, axx, axy FROM objects ORDER BY id",
            )
            .map_err(|e| self.fail(e))?;
        let rows = statement
            .query_map([], |r| {
                let axis: (Option<f64>, Option<f64>) = (r.get(8)?, r.get(9)?);
                Ok(Registered {
                    id: r.get::<_, i64>(0)? as u64,
                    centre_of_mass: [r.get(1)?, r.get(2)?, r.get(3)?],
                    extent: [r.get(4)?, r.get(5)?, r.get(6)?],
                    major_axis: match axis {
                        (Some(x), Some(y)) => Some([x, y]),
                        _ => None,
                    },
                    extracted: r.get::<_, i64>(7)? != 0,
                })
            })
            .map_err(|e| self.fail(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.fail(e))
    }

    /// The id after the highest ever given.
    pub fn next_id(&self) -> Result<u64, StoreError> {
        let max: Option<i64> = self
            .conn
            .query_row("SELECT MAX(id) FROM objects", [], |r| r.get(0))
            .map_err(|e| self.fail(e))?;
        Ok(max.map_or(1, |m| m as u64 + 1))
    }

    /// Records model `version`'s objects, in one transaction.
    pub fn record_model(
        &mut self,
        version: u64,
        objects: &[ObjectReport],
    ) -> Result<(), StoreError> {
        let tx = self.conn.transaction().map_err(|e| StoreError {
            path: self.path.clone(),
            reason: e.to_string(),
        })?;
        for o in objects {
            let [cx, cy, cz] = o.centre_of_mass;
            let [ex, ey, ez] = o.extent;
            let [m0, m1, m2] = o.mass_kg;
            tx.execute(
                "INSERT INTO objects (id, first_model, last_model, cx, cy, cz, ex, ey, ez,
                                      mass_min, mass, mass_max, axx, axy)
                 VALUES (?1, ?2, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)
                 ON CONFLICT(id) DO UPDATE SET last_model = ?2, cx = ?3, cy = ?4, cz = ?5,
                     ex = ?6, ey = ?7, ez = ?8, mass_min = ?9, mass = ?10, mass_max = ?11,
                     axx = ?12, axy = ?13",
                params![
                    o.id as i64,
                    version as i64,
                    cx,
                    cy,
                    cz,
                    ex,
                    ey,
                    ez,
                    m0,
                    m1,
                    m2,
                    o.major_axis[0],
                    o.major_axis[1]
                ],
            )
            .map_err(|e| StoreError {
                path: self.path.clone(),
                reason: e.to_string(),
            })?;
        }
        tx.commit().map_err(|e| self.fail(e))
    }

    /// Records an extraction (and, when it succeeded, marks its object taken), in one
    /// transaction; returns its journal number.
    pub fn record_extraction(&mut self, e: &Extraction) -> Result<u64, StoreError> {
        let path = self.path.clone();
        let fail = |err: rusqlite::Error| StoreError {
            path: path.clone(),
            reason: err.to_string(),
        };
        let tx = self.conn.transaction().map_err(fail)?;
        let w = e.wrench.map(|w| w.map(Some)).unwrap_or([None; 6]);
        let [m0, m1, m2] = e.predicted_mass_kg;
        tx.execute(
            "INSERT INTO journal (object, succeeded, fx, fy, fz, tx, ty, tz, model,
                                  mass_min, mass, mass_max, recorded)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
            params![
                e.object as i64,
                i64::from(e.succeeded),
                w[0],
                w[1],
                w[2],
                w[3],
                w[4],
                w[5],
                e.model_version as i64,
                m0,
                m1,
                m2,
                e.recorded_unix_s
            ],
        )
        .map_err(fail)?;
        let entry = tx.last_insert_rowid() as u64;
        if e.breakaway.is_some() || e.density_observed.is_some() || e.friction_observed.is_some() {
            let b = e.breakaway.map(|b| b.map(Some)).unwrap_or([None; 3]);
            tx.execute(
                "INSERT INTO measurements (entry, bkx, bky, bkz, density_observed, friction_observed)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![
                    entry as i64,
                    b[0],
                    b[1],
                    b[2],
                    e.density_observed,
                    e.friction_observed
                ],
            )
            .map_err(fail)?;
        }
        if e.succeeded {
            tx.execute(
                "UPDATE objects SET extracted = 1 WHERE id = ?1",
                params![e.object as i64],
            )
            .map_err(fail)?;
        }
        tx.commit().map_err(fail)?;
        Ok(entry)
    }

    /// Records the friction scale journal entry `entry`'s breakaway observed (found after
    /// the entry was written).
    pub fn record_friction(&mut self, entry: u64, observed: f64) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO measurements (entry, friction_observed) VALUES (?1, ?2)
                 ON CONFLICT(entry) DO UPDATE SET friction_observed = ?2",
                params![entry as i64, observed],
            )
            .map_err(|e| self.fail(e))?;
        Ok(())
    }

    /// The whole journal, oldest first.
    pub fn journal(&self) -> Result<Vec<Extraction>, StoreError> {
        let mut statement = self
            .conn
            .prepare(
                "SELECT j.entry, object, succeeded, fx, fy, fz, tx, ty, tz, model, mass_min, mass,
                        mass_max, recorded, bkx, bky, bkz, density_observed, friction_observed
                 FROM journal j LEFT JOIN measurements m ON m.entry = j.entry
                 ORDER BY j.entry",
            )
            .map_err(|e| self.fail(e))?;
        let rows = statement
            .query_map([], |r| {
                let f: [Option<f64>; 6] = [
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                    r.get(7)?,
                    r.get(8)?,
                ];
                Ok(Extraction {
                    entry: r.get::<_, i64>(0)? as u64,
                    object: r.get::<_, i64>(1)? as u64,
                    succeeded: r.get::<_, i64>(2)? != 0,
                    wrench: f
                        .iter()
                        .all(Option::is_some)
                        .then(|| f.map(|v| v.unwrap_or(0.0))),
                    model_version: r.get::<_, i64>(9)? as u64,
                    predicted_mass_kg: [r.get(10)?, r.get(11)?, r.get(12)?],
                    recorded_unix_s: r.get(13)?,
                    breakaway: match (r.get(14)?, r.get(15)?, r.get(16)?) {
                        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
                        _ => None,
                    },
                    density_observed: r.get(17)?,
                    friction_observed: r.get(18)?,
                })
            })
            .map_err(|e| self.fail(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.fail(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(id: u64) -> ObjectReport {
        ObjectReport {
            id,
            shape: "cuboid".into(),
            centre_of_mass: [id as f64, 0.0, 0.1],
            extent: [0.4, 0.3, 0.2],
            major_axis: [1.0, 0.0, 0.0],
            volume_m3: 0.024,
            mass_kg: [10.0, 17.0, 58.0],
            hidden: 0.0,
            seen_m2: 0.12,
            effort: None,
            effort_error: None,
            feasible: false,
            contacts: Vec::new(),
            manifold: Vec::new(),
        }
    }

    #[test]
    fn the_registry_and_the_journal_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        {
            let mut s = Store::open(dir.path()).unwrap();
            assert_eq!(s.next_id().unwrap(), 1);
            s.record_model(1, &[object(1), object(2)]).unwrap();
            s.record_model(2, &[object(2), object(3)]).unwrap();
            let e = Extraction {
                entry: 0,
                object: 2,
                succeeded: true,
                wrench: Some([0.0, 0.0, 166.8, 0.0, 0.1, 0.0]),
                breakaway: Some([40.0, 0.0, 20.0]),
                density_observed: Some(1.2),
                friction_observed: Some(0.8),
                model_version: 2,
                predicted_mass_kg: [10.0, 17.0, 58.0],
                recorded_unix_s: 1.0,
            };
            assert_eq!(s.record_extraction(&e).unwrap(), 1);
            let failed = Extraction {
                succeeded: false,
                wrench: None,
                breakaway: None,
                density_observed: None,
                friction_observed: None,
                object: 3,
                ..e
            };
            assert_eq!(s.record_extraction(&failed).unwrap(), 2);
        }
        let s = Store::open(dir.path()).unwrap();
        assert_eq!(s.next_id().unwrap(), 4);
        let r = s.registry().unwrap();
        assert_eq!(
            r.iter().map(|o| (o.id, o.extracted)).collect::<Vec<_>>(),
            vec![(1, false), (2, true), (3, false)]
        );
        let j = s.journal().unwrap();
        assert_eq!(j.len(), 2);
        assert_eq!(
            (j[0].object, j[0].succeeded, j[0].wrench.unwrap()[2]),
            (2, true, 166.8)
        );
        assert_eq!((j[1].object, j[1].succeeded, j[1].wrench), (3, false, None));
        assert_eq!(
            (
                j[0].breakaway,
                j[0].density_observed,
                j[0].friction_observed
            ),
            (Some([40.0, 0.0, 20.0]), Some(1.2), Some(0.8))
        );
        assert_eq!(
            (
                j[1].breakaway,
                j[1].density_observed,
                j[1].friction_observed
            ),
            (None, None, None)
        );
        assert_eq!(r[0].major_axis, Some([1.0, 0.0]));
        // A friction fit found later: it replaces entry 1's, and adds entry 2's.
        let mut s = s;
        s.record_friction(1, 0.7).unwrap();
        s.record_friction(2, 1.1).unwrap();
        let j = s.journal().unwrap();
        assert_eq!(
            (
                j[0].friction_observed,
                j[0].breakaway,
                j[1].friction_observed
            ),
            (Some(0.7), Some([40.0, 0.0, 20.0]), Some(1.1))
        );
    }

    #[test]
    fn a_registry_written_before_axes_were_kept_opens_with_none() {
        let dir = tempfile::tempdir().unwrap();
        // The objects table as the first releases wrote it.
        let old = Connection::open(dir.path().join(FILE)).unwrap();
        old.execute_batch(OBJECTS_TABLE).unwrap();
        old.execute_batch(
            "INSERT INTO objects VALUES (7, 1, 3, 0.1, 0.2, 0.05, 0.4, 0.3, 0.1, 1, 2, 3, 0);",
        )
        .unwrap();
        drop(old);
        let mut s = Store::open(dir.path()).unwrap();
        let r = s.registry().unwrap();
        assert_eq!((r[0].id, r[0].major_axis), (7, None));
        assert_eq!(r[0].centre_of_mass, [0.1, 0.2, 0.05]);
        // A new model writes the axis; reopening finds it.
        s.record_model(4, &[object(7)]).unwrap();
        drop(s);
        let s = Store::open(dir.path()).unwrap();
        assert_eq!(s.registry().unwrap()[0].major_axis, Some([1.0, 0.0]));
    }
}
