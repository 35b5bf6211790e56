//! A run's log as its directory holds it: `log.bin` and the parts a restarted recorder
//! wrote (`log.1.bin`, ...), or the run's MCAP alone when it was kept (or shared) so.

use crate::log::{read_frames, read_part, Header, Log, LogError, Record, RunMeta, MAGIC, MAX_FRAME};
use std::io::Read;
use std::path::Path;

/// A run's whole log: `log.bin` and the parts a restarted recorder wrote
/// (`log.1.bin`, ...), records in order. `torn` reports the first part's tear; a part
/// that cannot be read at all is skipped and named in `skipped_parts` (the first,
/// `log.bin`, holds the header and must be readable).
pub fn read_run(run_dir: &Path) -> Result<Log, LogError> {
    let mut records = Vec::new();
    let meta = for_each_in_run(run_dir, |r| records.push(r))?;
    Ok(Log { header: meta.header, records, torn: meta.torn, skipped_parts: meta.skipped_parts })
}

/// As [`read_run`], handing each record to `each` as it is read instead of keeping them:
/// the reader's memory does not grow with the run (a 30 min soak's 3.7 GB log, read
/// whole and then decoded, took the report to 10.5 GB).
pub fn for_each_in_run(run_dir: &Path, mut each: impl FnMut(Record)) -> Result<RunMeta, LogError> {
    // A run kept (or shared) as its MCAP alone is read from that.
    if !run_dir.join("log.bin").exists() && run_dir.join("run.mcap").exists() {
        let log = crate::mcap::read(&run_dir.join("run.mcap"))?;
        let records = log.records.len();
        log.records.into_iter().for_each(&mut each);
        return Ok(RunMeta { header: log.header, records, torn: log.torn, skipped_parts: log.skipped_parts });
    }
    let first = run_dir.join("log.bin");
    let (header, mut records, mut torn) = read_part(&first, &mut each)?;
    let mut skipped_parts = Vec::new();
    for n in 1.. {
        let part = run_dir.join(format!("log.{n}.bin"));
        if !part.exists() {
            break;
        }
        match read_part(&part, &mut each) {
            Ok((_, more, part_torn)) => {
                records += more;
                if torn.is_none() {
                    torn = part_torn.map(|t| format!("log.{n}.bin: {t}"));
                }
            }
            Err(e) => skipped_parts.push(e.to_string()),
        }
    }
    Ok(RunMeta { header, records, torn, skipped_parts })
}

/// The header of a run's log (its config, mode and versions), without its records.
pub fn read_run_header(run_dir: &Path) -> Result<Header, LogError> {
    let first = run_dir.join("log.bin");
    if !first.exists() && run_dir.join("run.mcap").exists() {
        return Ok(crate::mcap::read(&run_dir.join("run.mcap"))?.header);
    }
    let file = std::fs::File::open(&first).map_err(|source| LogError::Io { path: first.clone(), source })?;
    // The header frame is the first, at most MAX_FRAME long: what follows within that
    // many bytes is read (and torn at the cut), the rest of the file never.
    let input = std::io::BufReader::new(file).take(MAGIC.len() as u64 + 8 + u64::from(MAX_FRAME));
    read_frames(input, &mut |_| {}).map(|(header, _, _)| header).map_err(|e| match e {
        LogError::Io { source, .. } => LogError::Io { path: first.clone(), source },
        e => LogError::In { path: first.clone(), source: Box::new(e) },
    })
}
