//! The interchange CSV: one row per (run, scan, task).
//!
//! ```text
//! run,arm,seed,iteration,task,successes,episodes,kind,instrument[,scan][,return,return_sd][,weights]
//! ```
//! `kind` is `canonical`, `repeat` or `tare`. The optional `scan` column labels scans that would
//! otherwise share run, iteration, kind and instrument (several repeat scans of one checkpoint);
//! without it, the k-th row of a task within such a group belongs to the k-th scan of the group.
//! The optional `return` and `return_sd` columns carry the mean and population SD of the
//! episode returns of that task in that scan ([`super::returns`]); the optional `weights`
//! column names the scored weights (e.g. their sha256), which at iteration 0 identifies a run's
//! base checkpoint. Other columns are ignored. Errors name the file, the data row (1 = first row under the
//! header), the line and the column.

use std::collections::BTreeMap;
use std::path::Path;

use super::{bounds, Loaded, Scan, TaskCount};
use crate::error::{Error, Result};
use crate::scan::ScanKind;

/// The columns every interchange CSV must have.
pub const COLUMNS: [&str; 9] = [
    "run",
    "arm",
    "seed",
    "iteration",
    "task",
    "successes",
    "episodes",
    "kind",
    "instrument",
];

/// Optional columns of the interchange CSV, in the order of `CsvTable::optional`.
pub const OPTIONAL: [&str; 4] = ["scan", "return", "return_sd", "weights"];

/// A located CSV reader shared with the RETURNS.csv reader of [`crate::screen`].
pub(crate) struct CsvTable {
    pub path: std::path::PathBuf,
    pub columns: Vec<usize>,
    pub optional: Vec<Option<usize>>,
    pub rows: Vec<(usize, u64, ::csv::StringRecord)>,
}

impl CsvTable {
    /// Read a CSV whose header must contain `required` (and may contain `optional`).
    pub fn read(path: &Path, required: &[&str], optional: &[&str]) -> Result<CsvTable> {
        let text = super::json::read_nonempty(path)?;
        let mut rdr = ::csv::ReaderBuilder::new()
            .trim(::csv::Trim::All)
            .from_reader(text.as_bytes());
        let err = |row: usize, line: u64, column: &str, reason: String| {
            csv_error(path, row, line, column, reason)
        };
        let header = rdr
            .headers()
            .map_err(|e| err(0, 1, "(header)", e.to_string()))?
            .clone();
        let names: Vec<String> = header
            .iter()
            .map(|h| h.trim_start_matches('\u{feff}').to_string())
            .collect();
        let columns = required_columns(path, &names, required)?;
        let find = |c: &str| names.iter().position(|h| h == c);
        let optional = optional.iter().map(|c| find(c)).collect();
        let mut rows = Vec::new();
        for (i, rec) in rdr.records().enumerate() {
            let row = i + 1;
            let rec = rec.map_err(|e| {
                let line = e.position().map_or(0, |p| p.line());
                let reason = match e.kind() {
                    ::csv::ErrorKind::UnequalLengths {
                        expected_len, len, ..
                    } => format!("row has {len} fields, the header has {expected_len}"),
                    _ => e.to_string(),
                };
                err(row, line, "(row)", reason)
            })?;
            let line = rec.position().map_or(0, |p| p.line());
            rows.push((row, line, rec));
        }
        if rows.is_empty() {
            return Err(err(
                0,
                1,
                "(header)",
                "no data rows under the header".into(),
            ));
        }
        Ok(CsvTable {
            path: path.to_path_buf(),
            columns,
            optional,
            rows,
        })
    }

    pub fn error(&self, row: usize, line: u64, column: &str, reason: impl Into<String>) -> Error {
        csv_error(&self.path, row, line, column, reason.into())
    }
}

fn csv_error(path: &Path, row: usize, line: u64, column: &str, reason: String) -> Error {
    Error::Csv {
        path: path.to_path_buf(),
        row,
        line,
        column: column.to_string(),
        reason,
    }
}

/// The field of each `required` column in the header `names`, which names no column twice (a
/// repeated name would leave it to chance which of the columns is read).
fn required_columns(path: &Path, names: &[String], required: &[&str]) -> Result<Vec<usize>> {
    for (i, h) in names.iter().enumerate() {
        if let Some(j) = names[..i].iter().position(|x| x == h) {
            return Err(csv_error(
                path,
                0,
                1,
                h,
                format!(
                    "the header names this column twice (fields {} and {})",
                    j + 1,
                    i + 1
                ),
            ));
        }
    }
    let mut columns = Vec::new();
    for c in required {
        match names.iter().position(|h| h == c) {
            Some(i) => columns.push(i),
            None => {
                return Err(csv_error(
                    path,
                    0,
                    1,
                    c,
                    format!("missing column (the header has: {})", names.join(",")),
                ))
            }
        }
    }
    Ok(columns)
}

/// A located cell.
pub(crate) struct Cell<'a> {
    pub table: &'a CsvTable,
    pub row: usize,
    pub line: u64,
    pub column: &'a str,
    pub text: &'a str,
}

impl Cell<'_> {
    pub fn fail(&self, reason: impl Into<String>) -> Error {
        self.table.error(self.row, self.line, self.column, reason)
    }

    pub fn nonempty(&self) -> Result<String> {
        if self.text.is_empty() {
            return Err(self.fail("empty"));
        }
        Ok(self.text.to_string())
    }

    /// A non-negative whole number of any size, with a reason that says what is wrong when it
    /// is not.
    pub fn whole(&self) -> Result<u64> {
        if let Ok(v) = self.text.parse::<u64>() {
            return Ok(v);
        }
        if self.text.is_empty() {
            return Err(self.fail("empty"));
        }
        let digits = self.text.strip_prefix('+').unwrap_or(self.text);
        if !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
            return Err(self.fail(format!(
                "{} is too large (more than {})",
                self.text,
                u64::MAX
            )));
        }
        Err(match self.text.parse::<f64>() {
            Ok(v) if v.is_nan() => self.fail("NaN is not a count"),
            Ok(v) if v < 0.0 => self.fail(format!("negative count {}", self.text)),
            Ok(_) => self.fail(format!("{:?} is not a whole number", self.text)),
            Err(_) => self.fail(format!("{:?} is not a number", self.text)),
        })
    }

    /// A count: a whole number of at most [`bounds::MAX_COUNT`].
    pub fn count(&self) -> Result<u64> {
        bounds::check_count(self.whole()?).map_err(|r| self.fail(r))
    }

    /// An iteration: a whole number of at most [`bounds::MAX_ITERATION`].
    pub fn iteration(&self) -> Result<u64> {
        bounds::check_iteration(self.whole()?).map_err(|r| self.fail(r))
    }

    /// A finite real number.
    pub fn real(&self) -> Result<f64> {
        if self.text.is_empty() {
            return Err(self.fail("empty"));
        }
        match self.text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(v) => Err(self.fail(format!("{v} is not a finite number"))),
            Err(_) => Err(self.fail(format!("{:?} is not a number", self.text))),
        }
    }
}

/// The cell of an optional column, when the header has it.
pub(crate) fn optional_cell<'a>(
    t: &'a CsvTable,
    row: usize,
    line: u64,
    rec: &'a ::csv::StringRecord,
    col: usize,
    name: &'a str,
) -> Option<Cell<'a>> {
    let i = t.optional[col]?;
    Some(Cell {
        text: rec.get(i).unwrap_or(""),
        ..cell(t, row, line, rec, 0, name)
    })
}

pub(crate) fn cell<'a>(
    t: &'a CsvTable,
    row: usize,
    line: u64,
    rec: &'a ::csv::StringRecord,
    col: usize,
    name: &'a str,
) -> Cell<'a> {
    Cell {
        table: t,
        row,
        line,
        column: name,
        text: rec.get(t.columns[col]).unwrap_or(""),
    }
}

fn parse_kind(c: &Cell) -> Result<ScanKind> {
    match c.text {
        "canonical" => Ok(ScanKind::Canonical),
        "repeat" => Ok(ScanKind::Repeat),
        "tare" => Ok(ScanKind::Tare),
        other => Err(c.fail(format!("{other:?} is not one of canonical, repeat, tare"))),
    }
}

/// Load an interchange CSV into scans.
pub(crate) fn load_csv(path: &Path) -> Result<Vec<Loaded>> {
    let t = CsvTable::read(path, &COLUMNS, &OPTIONAL)?;
    let mut scans = Scans::default();
    for (row, line, rec) in &t.rows {
        scans.add(&t, *row, *line, rec)?;
    }
    Ok(scans.finish(path, t.optional[0].is_some()))
}

/// (run, iteration, kind, instrument, scan label): one scan of the CSV.
type Key = (String, u64, ScanKind, String, String);

/// A scan under construction.
struct Building {
    arm: String,
    seed: u64,
    rows: Vec<usize>,
    tasks: Vec<TaskCount>,
    /// The `weights` cell of the scan's first row that has one, and that row.
    weights: Option<(String, usize)>,
}

/// The scans of a CSV as its rows are read, in the order they first appear.
#[derive(Default)]
struct Scans {
    scans: BTreeMap<Key, Building>,
    order: Vec<Key>,
    /// Run → (arm, seed, first row): one arm and seed per run.
    run_meta: BTreeMap<String, (String, u64, usize)>,
    /// Without a `scan` column: rows seen so far per (run, iteration, kind, instrument, task).
    occurrences: BTreeMap<(String, u64, ScanKind, String, String), usize>,
}

/// The required cells of one data row, parsed.
struct Row {
    run: String,
    arm: String,
    seed: u64,
    iteration: u64,
    task: String,
    successes: u64,
    episodes: u64,
    kind: ScanKind,
    instrument: String,
}

impl Row {
    fn parse<'a>(c: impl Fn(usize) -> Cell<'a>) -> Result<Row> {
        let run = c(0).nonempty()?;
        let arm = c(1).nonempty()?;
        let seed = c(2).whole()?;
        let iteration = c(3).iteration()?;
        let task = c(4).nonempty()?;
        let successes = c(5).count()?;
        let episodes = c(6).count()?;
        if successes > episodes {
            return Err(c(5).fail(format!("{successes} successes exceed {episodes} episodes")));
        }
        Ok(Row {
            run,
            arm,
            seed,
            iteration,
            task,
            successes,
            episodes,
            kind: parse_kind(&c(7))?,
            instrument: c(8).nonempty()?,
        })
    }
}

impl Scans {
    /// Reads one data row into its scan.
    fn add(
        &mut self,
        t: &CsvTable,
        row: usize,
        line: u64,
        rec: &::csv::StringRecord,
    ) -> Result<()> {
        let c = |i: usize| cell(t, row, line, rec, i, COLUMNS[i]);
        let r = Row::parse(c)?;
        self.check_run(&r, row, c)?;
        let label = self.label(&r, t.optional[0].map(|i| rec.get(i).unwrap_or("")));
        let key: Key = (
            r.run.clone(),
            r.iteration,
            r.kind,
            r.instrument.clone(),
            label,
        );
        let order = &mut self.order;
        let b = self.scans.entry(key.clone()).or_insert_with(|| {
            order.push(key.clone());
            Building {
                arm: r.arm.clone(),
                seed: r.seed,
                rows: Vec::new(),
                tasks: Vec::new(),
                weights: None,
            }
        });
        if b.tasks.iter().any(|x| x.name == r.task) {
            return Err(c(4).fail(format!(
                "task {:?} appears twice in the scan of run {:?} at iteration {} \
                 (kind {}, scan label {:?}); label repeat scans with a `scan` column",
                r.task,
                r.run,
                r.iteration,
                r.kind.as_str(),
                key.4
            )));
        }
        let opt = |i: usize| optional_cell(t, row, line, rec, i, OPTIONAL[i]);
        let returns = super::returns::of_cells(opt(1), opt(2))?;
        scan_weights(&mut b.weights, opt(3), row)?;
        b.rows.push(row);
        b.tasks.push(TaskCount {
            index: None,
            name: r.task,
            successes: r.successes,
            episodes: r.episodes,
            failed: 0,
            returns,
        });
        Ok(())
    }

    /// Every row of a run names the arm and seed of its first row.
    fn check_run<'a>(&mut self, r: &Row, row: usize, c: impl Fn(usize) -> Cell<'a>) -> Result<()> {
        let Row { run, arm, seed, .. } = r;
        match self.run_meta.get(run) {
            None => {
                self.run_meta.insert(run.clone(), (arm.clone(), *seed, row));
            }
            Some((a, s, first)) => {
                if a != arm {
                    return Err(c(1).fail(format!(
                        "run {run:?} has arm {a:?} at row {first}, {arm:?} here"
                    )));
                }
                if s != seed {
                    return Err(c(2).fail(format!(
                        "run {run:?} has seed {s} at row {first}, {seed} here"
                    )));
                }
            }
        }
        Ok(())
    }

    /// The row's scan label: its `scan` cell, or without that column `#k` for the k-th row of
    /// its task among the rows of the same run, iteration, kind and instrument.
    fn label(&mut self, r: &Row, scan_cell: Option<&str>) -> String {
        match scan_cell {
            Some(text) => text.to_string(),
            None => {
                let k = self
                    .occurrences
                    .entry((
                        r.run.clone(),
                        r.iteration,
                        r.kind,
                        r.instrument.clone(),
                        r.task.clone(),
                    ))
                    .or_insert(0);
                *k += 1;
                format!("#{k}")
            }
        }
    }

    /// The scans in first-appearance order, each named by its file and rows.
    fn finish(mut self, path: &Path, labelled: bool) -> Vec<Loaded> {
        let mut out = Vec::new();
        for key in self.order {
            let b = self
                .scans
                .remove(&key)
                .expect("every key in order was inserted");
            let (run, iteration, kind, instrument, label) = key;
            let rows = describe_rows(&b.rows);
            let source = if labelled && !label.is_empty() {
                format!("{} {rows} (scan {label:?})", path.display())
            } else {
                format!("{} {rows}", path.display())
            };
            out.push(Loaded {
                run,
                arm: b.arm,
                seed: b.seed,
                dir: None,
                scan: Scan {
                    iteration,
                    kind,
                    instrument,
                    precision: None,
                    source,
                    protocol_episodes: None,
                    noise_seed: None,
                    weights_sha256: b.weights.map(|w| w.0),
                    tasks: b.tasks,
                    incomplete: Vec::new(),
                },
            });
        }
        out
    }
}

/// The rows of one scan name one set of weights (an empty cell names none).
fn scan_weights(acc: &mut Option<(String, usize)>, c: Option<Cell>, row: usize) -> Result<()> {
    let Some(c) = c.filter(|c| !c.text.is_empty()) else {
        return Ok(());
    };
    match acc {
        None => *acc = Some((c.text.to_string(), row)),
        Some((w, first)) if w != c.text => {
            return Err(c.fail(format!(
                "{:?}, but row {first} of the same scan names weights {w:?}",
                c.text
            )))
        }
        Some(_) => {}
    }
    Ok(())
}

/// "row 4" or "rows 4–10" (or a list when the rows are not contiguous).
fn describe_rows(rows: &[usize]) -> String {
    match rows {
        [one] => format!("row {one}"),
        _ if rows.windows(2).all(|w| w[1] == w[0] + 1) => {
            format!("rows {}–{}", rows[0], rows[rows.len() - 1])
        }
        _ => format!(
            "rows {}",
            rows.iter()
                .map(|r| r.to_string())
                .collect::<Vec<_>>()
                .join(",")
        ),
    }
}
