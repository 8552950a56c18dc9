//! CSV files through the `csv` crate with serde records: what every CSV the project reads or
//! writes goes through, so quoting, line endings and number formats are the crate's and the
//! error messages are the same everywhere (the file, the line and the column).
//!
//! Writing: a row is a `#[derive(Serialize)]` struct (nested structs, tuples and slices are
//! written as consecutive fields), the header a list of names written first. Floats are
//! written through [`Fixed`] (`{:.N}`) or [`Shortest`] (`{}`): the crate's own float format
//! (ryu: `1.0`, `1e-7`) is not the one the files have always had. [`write_atomically`] writes a
//! whole file, [`to_text`] the same text in memory, [`Appender`] a log that grows row by row.
//!
//! Reading: [`Table::parse`] splits a text into a header and rows, each with its line number;
//! [`Row::deserialize`] (by position) and [`Row::deserialize_by_name`] (by header) turn a row
//! into a `#[derive(Deserialize)]` struct, with errors such as
//! `runs/a/trials.csv line 7: column `steps`: `x7` is not a number`.

use std::fmt;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Serialize, Serializer};

use crate::error::{Error, Result};

/// A float written with `DECIMALS` digits after the point, as `format!("{:.DECIMALS$}")`
/// (`NaN` and `inf` as Rust writes them).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fixed<const DECIMALS: usize>(pub f64);

impl<const DECIMALS: usize> Serialize for Fixed<DECIMALS> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(&format_args!("{:.*}", DECIMALS, self.0))
    }
}

/// A value written as `format!("{}")`: for a float, the fewest digits that read back to the
/// same value, never in exponent form (`3`, `0.1`, `12.345678`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shortest<T>(pub T);

impl<T: fmt::Display> Serialize for Shortest<T> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(&self.0)
    }
}

/// A flag written as `1` or `0` (the crate writes `true` and `false`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ZeroOne(pub bool);

impl Serialize for ZeroOne {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_u8(self.0 as u8)
    }
}

/// The writer every file here uses: `,` between fields, `\n` after each row, quotes only
/// around a field that holds a comma, a quote or a line break, and no header of its own (the
/// caller's comes first). Rows may differ in length, as they always could: a reader checks.
fn builder() -> csv::WriterBuilder {
    let mut b = csv::WriterBuilder::new();
    b.has_headers(false)
        .flexible(true)
        .terminator(csv::Terminator::Any(b'\n'));
    b
}

/// Writes `header` and then `rows` to `w`.
fn write_rows<W: std::io::Write, R: Serialize>(
    w: W,
    header: &[impl AsRef<str>],
    rows: impl IntoIterator<Item = R>,
) -> csv::Result<W> {
    let mut w = builder().from_writer(w);
    w.write_record(header.iter().map(AsRef::as_ref))?;
    for row in rows {
        w.serialize(row)?;
    }
    w.into_inner().map_err(|e| e.into_error().into())
}

/// `header` and `rows` as CSV text.
pub fn to_text<R: Serialize>(
    header: &[impl AsRef<str>],
    rows: impl IntoIterator<Item = R>,
) -> Result<String> {
    let bytes = write_rows(Vec::new(), header, rows)
        .map_err(|e| Error::State(format!("cannot write CSV: {e}")))?;
    // Every field came from a `str` or a number.
    String::from_utf8(bytes).map_err(|e| Error::State(format!("cannot write CSV: {e}")))
}

/// Writes `header` and `rows` to `path` as CSV, atomically (a temporary file beside it, renamed
/// over it): a reader, or an interrupted run, never sees half a file.
pub fn write_atomically<R: Serialize>(
    path: &Path,
    header: &[impl AsRef<str>],
    rows: impl IntoIterator<Item = R>,
) -> Result<()> {
    crate::config::write_atomically(path, |tmp| {
        let file = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        write_rows(file, header, rows)
            .map_err(std::io::Error::other)?
            .flush()
    })
}

/// A CSV log that grows a row at a time (a training run's episodes and updates). Each row is
/// in the file when [`Appender::append`] returns, so a run that is killed keeps what it logged
/// and a reader can follow the file while it grows.
pub struct Appender {
    writer: csv::Writer<std::fs::File>,
    path: PathBuf,
}

impl Appender {
    /// Opens `path` to append to it, first writing `header` if the file is new or empty; a file
    /// whose header is another (a log of an older version's columns) is refused by name rather
    /// than grown with rows of other widths.
    pub fn open(path: impl Into<PathBuf>, header: &[impl AsRef<str>]) -> Result<Appender> {
        let path = path.into();
        let io_err = |action, source| Error::Io {
            path: path.clone(),
            action,
            source,
        };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| io_err("open for appending", e))?;
        let empty = file
            .metadata()
            .map_err(|e| io_err("open for appending", e))?
            .len()
            == 0;
        if !empty {
            let mut reader = csv::ReaderBuilder::new()
                .has_headers(false)
                .from_path(&path)
                .map_err(|e| io_err("read file", std::io::Error::other(e)))?;
            let first = reader
                .records()
                .next()
                .transpose()
                .map_err(|e| io_err("read file", std::io::Error::other(e)))?;
            let found: Vec<String> = first.iter().flatten().map(str::to_string).collect();
            let wanted: Vec<&str> = header.iter().map(AsRef::as_ref).collect();
            if found != wanted {
                return Err(Error::State(format!(
                    "{}: its columns ({}) are not this version's ({}); continue the run with \
                     the version that started it, or start a new folder",
                    path.display(),
                    found.join(","),
                    wanted.join(",")
                )));
            }
        }
        let mut writer = builder().from_writer(file);
        if empty {
            writer
                .write_record(header.iter().map(AsRef::as_ref))
                .and_then(|()| writer.flush().map_err(csv::Error::from))
                .map_err(|e| io_err("write file", std::io::Error::other(e)))?;
        }
        Ok(Appender { writer, path })
    }

    /// Appends one row and flushes it to the file.
    pub fn append<R: Serialize>(&mut self, row: &R) -> Result<()> {
        self.writer
            .serialize(row)
            .and_then(|()| self.writer.flush().map_err(csv::Error::from))
            .map_err(|e| Error::Io {
                path: self.path.clone(),
                action: "write file",
                source: std::io::Error::other(e),
            })
    }

    /// The file this appends to.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Cuts a log back to a checkpoint: keeps the header and the rows whose first column (an
/// episode, update or iteration number) is below `first_dropped`; a row whose first field is
/// no number (a line cut short when a run was killed) goes too. Rewritten atomically, and only
/// when something is dropped; no file is no log yet.
pub fn truncate_log(path: &Path, first_dropped: u64) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let origin = path.display().to_string();
    let Some(table) = Table::parse(&text, &origin, Style::default())? else {
        return Ok(());
    };
    let header: Vec<&str> = table.header().iter().collect();
    let kept: Vec<Vec<&str>> = table
        .rows()
        .filter(|row| {
            let number = row.fields().get(0).and_then(|f| f.parse::<u64>().ok());
            number.is_some_and(|n| n < first_dropped)
        })
        .map(|row| row.fields().iter().collect())
        .collect();
    if kept.len() == table.rows().count() {
        return Ok(());
    }
    write_atomically(path, &header, kept)
}

/// How a text is split into rows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Style {
    /// Strip spaces and tabs around every field (and header name).
    pub trim: bool,
    /// Skip lines whose first non-blank character is `#`.
    pub comments: bool,
}

/// A CSV text split into its header (the first row) and the rows after it. Blank lines are
/// skipped, and so are comments where the [`Style`] allows them. Rows may have any number of
/// fields: the reader checks the count against the header, in its own words.
#[derive(Clone, Debug)]
pub struct Table {
    origin: String,
    header: csv::StringRecord,
    header_line: u64,
    /// Each row with its line in the file.
    rows: Vec<(u64, csv::StringRecord)>,
}

impl Table {
    /// Splits `text`; `origin` (a path) names it in errors. `None` if it holds no header.
    pub fn parse(text: &str, origin: &str, style: Style) -> Result<Option<Table>> {
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(if style.trim {
                csv::Trim::All
            } else {
                csv::Trim::None
            })
            .comment(style.comments.then_some(b'#'))
            .from_reader(text.as_bytes());
        let mut lines = LineCounter::new(text, style.comments);
        let mut records = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| Error::Parse {
                origin: match e.position() {
                    Some(p) => format!("{origin} line {}", lines.line_at(p.byte())),
                    None => origin.to_string(),
                },
                message: e.to_string(),
            })?;
            let line = lines.line_at(record.position().map_or(0, |p| p.byte()));
            // The crate skips empty lines; a line of only spaces is one blank field.
            let blank = record.len() == 1 && record[0].trim().is_empty();
            // The crate's comments start at the line's first byte; these may be indented.
            let comment = style.comments
                && record
                    .get(0)
                    .is_some_and(|f| f.trim_start().starts_with('#'));
            if !blank && !comment {
                records.push((line, record));
            }
        }
        let mut records = records.into_iter();
        let Some((header_line, header)) = records.next() else {
            return Ok(None);
        };
        Ok(Some(Table {
            origin: origin.to_string(),
            header,
            header_line,
            rows: records.collect(),
        }))
    }

    /// The header's names.
    pub fn header(&self) -> &csv::StringRecord {
        &self.header
    }

    /// An error about the header, naming the file and the header's line.
    pub fn header_error(&self, message: impl fmt::Display) -> Error {
        at_line(&self.origin, self.header_line, message)
    }

    /// An error about the whole file (`origin: message`).
    pub fn error(&self, message: impl fmt::Display) -> Error {
        Error::Parse {
            origin: self.origin.clone(),
            message: message.to_string(),
        }
    }

    /// The rows after the header, in order.
    pub fn rows(&self) -> impl Iterator<Item = Row<'_>> {
        self.rows.iter().map(move |(line, record)| Row {
            table: self,
            line: *line,
            record,
        })
    }
}

/// Line numbers from byte offsets, counted here because the crate's are wrong after a skipped
/// line (BurntSushi/rust-csv#208, open): a record after blank lines or comments gets the
/// position where the reader resumed, the end of the record before it. So the skipped lines
/// are stepped over here the way the crate skips them, then the line breaks before counted.
struct LineCounter<'t> {
    text: &'t [u8],
    comments: bool,
    /// Bytes counted so far, and the line breaks among them (records come in order).
    counted: usize,
    breaks: u64,
}

impl<'t> LineCounter<'t> {
    fn new(text: &'t str, comments: bool) -> Self {
        LineCounter {
            text: text.as_bytes(),
            comments,
            counted: 0,
            breaks: 0,
        }
    }

    /// The line (1 for the first) of the record the reader reported at byte `resumed`.
    fn line_at(&mut self, resumed: u64) -> u64 {
        let t = self.text;
        let mut at = (resumed as usize).min(t.len());
        loop {
            match t.get(at) {
                Some(b'\r' | b'\n') => at += 1,
                Some(b'#') if self.comments => {
                    at = t[at..]
                        .iter()
                        .position(|&b| b == b'\n')
                        .map_or(t.len(), |i| at + i + 1)
                }
                _ => break,
            }
        }
        // A record's first line ends with `\n` or `\r\n`, or with a lone `\r` (old Macs).
        let from = self.counted.min(at);
        for (i, &b) in t[from..at].iter().enumerate() {
            let next = t.get(from + i + 1);
            if b == b'\n' || (b == b'\r' && next != Some(&b'\n')) {
                self.breaks += 1;
            }
        }
        self.counted = at;
        self.breaks + 1
    }
}

/// One row of a [`Table`].
#[derive(Clone, Copy, Debug)]
pub struct Row<'t> {
    table: &'t Table,
    line: u64,
    record: &'t csv::StringRecord,
}

impl<'t> Row<'t> {
    /// The row's line in the file (1 for the first line).
    pub fn line(&self) -> u64 {
        self.line
    }

    /// The row's fields.
    pub fn fields(&self) -> &'t csv::StringRecord {
        self.record
    }

    /// An error about this row: `origin line N: message`.
    pub fn error(&self, message: impl fmt::Display) -> Error {
        at_line(&self.table.origin, self.line(), message)
    }

    /// An error about field `index` of this row: `origin line N: column `name`: message`.
    pub fn column_error(&self, index: usize, message: impl fmt::Display) -> Error {
        let name = self.table.header.get(index).unwrap_or("?");
        self.error(format_args!("column `{name}`: {message}"))
    }

    /// The row as a `T` whose fields are the row's in order (a trailing `Vec` takes the rest).
    pub fn deserialize<T: DeserializeOwned>(&self) -> Result<T> {
        self.record
            .deserialize(None)
            .map_err(|e| self.deserialize_error(e))
    }

    /// The row as a `T` whose fields are named by the header (columns in any order; columns
    /// that `T` lacks are ignored).
    pub fn deserialize_by_name<T: DeserializeOwned>(&self) -> Result<T> {
        self.record
            .deserialize(Some(&self.table.header))
            .map_err(|e| self.deserialize_error(e))
    }

    /// The crate's error in the project's words: the column by name, the value as written.
    fn deserialize_error(&self, e: csv::Error) -> Error {
        use csv::DeserializeErrorKind as Kind;
        let csv::ErrorKind::Deserialize { err, .. } = e.kind() else {
            return self.error(e);
        };
        let Some(index) = err.field().map(|i| i as usize) else {
            return match err.kind() {
                Kind::UnexpectedEndOfRow => self.error(format_args!(
                    "{} fields, the header has {}",
                    self.record.len(),
                    self.table.header.len()
                )),
                kind => self.error(kind),
            };
        };
        let raw = self.record.get(index).unwrap_or("");
        match err.kind() {
            Kind::ParseInt(_) => match raw.parse::<f64>() {
                Ok(v) if v.fract() == 0.0 => {
                    self.column_error(index, format_args!("`{raw}` is out of range"))
                }
                Ok(_) => self.column_error(index, format_args!("`{raw}` is not a whole number")),
                Err(_) => self.column_error(index, format_args!("`{raw}` is not a number")),
            },
            Kind::ParseFloat(_) => {
                self.column_error(index, format_args!("`{raw}` is not a number"))
            }
            Kind::ParseBool(_) => {
                self.column_error(index, format_args!("`{raw}` is not true or false"))
            }
            kind => self.column_error(index, kind),
        }
    }
}

fn at_line(origin: &str, line: u64, message: impl fmt::Display) -> Error {
    Error::Parse {
        origin: format!("{origin} line {line}"),
        message: message.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Out<'a> {
        name: &'a str,
        count: u32,
        flag: ZeroOne,
        share: Shortest<f32>,
        loss: Fixed<3>,
        maybe: Option<Fixed<2>>,
        per_target: &'a [Fixed<1>],
        pairs: Vec<(u8, Shortest<f64>)>,
    }

    #[test]
    fn rows_are_written_in_the_formats_named() {
        let rows = [
            Out {
                name: "a",
                count: 3,
                flag: ZeroOne(true),
                share: Shortest(0.1),
                loss: Fixed(2.0),
                maybe: None,
                per_target: &[Fixed(1.26), Fixed(f64::NAN)],
                pairs: vec![(1, Shortest(3.0)), (2, Shortest(1e-7))],
            },
            Out {
                name: "b,\"c\"",
                count: 0,
                flag: ZeroOne(false),
                share: Shortest(3.0),
                loss: Fixed(-0.00049),
                maybe: Some(Fixed(1.005)),
                per_target: &[],
                pairs: vec![],
            },
        ];
        let text = to_text(&["h1", "h2"], &rows).unwrap();
        assert_eq!(
            text,
            "h1,h2\n\
             a,3,1,0.1,2.000,,1.3,NaN,1,3,2,0.0000001\n\
             \"b,\"\"c\"\"\",0,0,3,-0.000,1.00\n"
        );
    }

    #[test]
    fn files_are_replaced_whole_and_logs_grow() {
        let dir = std::env::temp_dir().join(format!("huauv-csv-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.csv");
        write_atomically(&path, &["a", "b"], [(1, Fixed::<1>(0.5))]).unwrap();
        write_atomically(&path, &["a", "b"], [(2, Fixed::<1>(1.5))]).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "a,b\n2,1.5\n");

        let log = dir.join("log.csv");
        let _ = std::fs::remove_file(&log);
        let mut a = Appender::open(&log, &["n", "x"]).unwrap();
        a.append(&(0, Shortest(0.25f32))).unwrap();
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "n,x\n0,0.25\n");
        drop(a);
        let mut a = Appender::open(&log, &["n", "x"]).unwrap();
        a.append(&(1, Shortest(2f32))).unwrap();
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "n,x\n0,0.25\n1,2\n");
        drop(a);
        // Another version's columns: refused by name, the file left as it was.
        let e = Appender::open(&log, &["n", "x", "y"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("log.csv") && e.contains("n,x,y"), "{e}");
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "n,x\n0,0.25\n1,2\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[derive(Debug, PartialEq, serde::Deserialize)]
    struct In {
        name: String,
        count: u32,
        rest: Vec<Option<f64>>,
    }

    #[test]
    fn rows_read_with_lines_and_columns_in_errors() {
        let text = "name,count,v1,v2\n\na,1,0.5,\n  \nb,x,1,2\nc,2.5,1,2\nd,-1,1,2\ne,1,1,zz\n";
        let table = Table::parse(text, "f.csv", Style::default())
            .unwrap()
            .unwrap();
        let rows: Vec<Row> = table.rows().collect();
        assert_eq!(rows.len(), 5);
        assert_eq!(rows[0].line(), 3);
        assert_eq!(
            rows[0].deserialize::<In>().unwrap(),
            In {
                name: "a".into(),
                count: 1,
                rest: vec![Some(0.5), None]
            }
        );
        let err = |r: &Row| r.deserialize::<In>().unwrap_err().to_string();
        assert_eq!(
            err(&rows[1]),
            "f.csv line 5: column `count`: `x` is not a number"
        );
        assert_eq!(
            err(&rows[2]),
            "f.csv line 6: column `count`: `2.5` is not a whole number"
        );
        assert_eq!(
            err(&rows[3]),
            "f.csv line 7: column `count`: `-1` is out of range"
        );
        assert_eq!(
            err(&rows[4]),
            "f.csv line 8: column `v2`: `zz` is not a number"
        );
        assert_eq!(table.header_error("bad").to_string(), "f.csv line 1: bad");
        assert!(
            Table::parse("\n\n", "f.csv", Style::default())
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn line_numbers_count_blank_lines_comments_and_line_breaks_in_quotes() {
        // The crate's own line numbers are wrong for all three (rust-csv#208).
        let text = "# c\r\n\r\nh\r\n\r\n  \r\n\"q\nq\",1\r\n# d\n\nz\n";
        let style = Style {
            trim: false,
            comments: true,
        };
        let table = Table::parse(text, "f.csv", style).unwrap().unwrap();
        assert_eq!(table.header_error("x").to_string(), "f.csv line 3: x");
        let lines: Vec<u64> = table.rows().map(|r| r.line()).collect();
        assert_eq!(lines, [6, 10]);
        assert_eq!(&table.rows().next().unwrap().fields()[0], "q\nq");
        // Without comments, a `#` line is a row.
        let table = Table::parse("h\n\n#x\n\ny\n", "f.csv", Style::default())
            .unwrap()
            .unwrap();
        let lines: Vec<u64> = table.rows().map(|r| r.line()).collect();
        assert_eq!(lines, [3, 5]);
    }

    #[derive(Debug, PartialEq, serde::Deserialize)]
    struct Named {
        x: f32,
        y: f32,
    }

    #[test]
    fn named_columns_trimmed_and_comments_skipped() {
        let style = Style {
            trim: true,
            comments: true,
        };
        let text = "# c\n  # indented\n y , x \n 2 , 1 \n3,oops\n";
        let table = Table::parse(text, "p.csv", style).unwrap().unwrap();
        let rows: Vec<Row> = table.rows().collect();
        assert_eq!(
            rows[0].deserialize_by_name::<Named>().unwrap(),
            Named { x: 1.0, y: 2.0 }
        );
        assert_eq!(
            rows[1]
                .deserialize_by_name::<Named>()
                .unwrap_err()
                .to_string(),
            "p.csv line 5: column `x`: `oops` is not a number"
        );
        assert_eq!(rows[1].line(), 5);
        assert_eq!(table.header_error("h").to_string(), "p.csv line 3: h");
    }
}
