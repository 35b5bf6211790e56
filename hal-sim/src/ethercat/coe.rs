//! CANopen over EtherCAT: the drive's object dictionary and its SDO server (ETG1000.6
//! §5.6; CiA 301 for the SDO commands and abort codes). Expedited and normal transfers,
//! no segmented ones (every object fits one mailbox) and no complete access (the SII's
//! CoE details say so).

use std::collections::BTreeMap;

/// A mailbox header's type: CoE.
pub const MAILBOX_COE: u8 = 0x03;
const COE_SDO_REQUEST: u16 = 2;
const COE_SDO_RESPONSE: u16 = 3;

/// CiA 301 abort codes the server answers with.
pub mod abort {
    pub const UNSUPPORTED_COMMAND: u32 = 0x0504_0001;
    pub const READ_ONLY: u32 = 0x0601_0002;
    pub const NO_OBJECT: u32 = 0x0602_0000;
    pub const LENGTH_MISMATCH: u32 = 0x0607_0010;
    pub const NO_SUBINDEX: u32 = 0x0609_0011;
    pub const VALUE_RANGE: u32 = 0x0609_0030;
    pub const WRONG_STATE: u32 = 0x0800_0022;
}

/// One entry's value and access.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    pub value: Vec<u8>,
    pub writable: bool,
}

/// The object dictionary: (index, subindex) to entry.
#[derive(Debug, Clone, Default)]
pub struct Dictionary {
    entries: BTreeMap<(u16, u8), Entry>,
}

impl Dictionary {
    pub fn add(&mut self, index: u16, sub: u8, value: &[u8], writable: bool) {
        self.entries.insert((index, sub), Entry { value: value.to_vec(), writable });
    }

    pub fn get(&self, index: u16, sub: u8) -> Option<&[u8]> {
        self.entries.get(&(index, sub)).map(|e| e.value.as_slice())
    }

    pub fn u32(&self, index: u16, sub: u8) -> u32 {
        let v = self.get(index, sub).unwrap_or(&[]);
        let mut b = [0u8; 4];
        b[..v.len().min(4)].copy_from_slice(&v[..v.len().min(4)]);
        u32::from_le_bytes(b)
    }

    pub fn i32(&self, index: u16, sub: u8) -> i32 {
        let v = self.get(index, sub).unwrap_or(&[]);
        match v.len() {
            1 => i32::from(v[0] as i8),
            2 => i32::from(i16::from_le_bytes([v[0], v[1]])),
            _ => self.u32(index, sub) as i32,
        }
    }

    /// Set a value the drive itself owns (no access check; the length is the entry's).
    pub fn set(&mut self, index: u16, sub: u8, value: &[u8]) {
        if let Some(e) = self.entries.get_mut(&(index, sub)) {
            let n = e.value.len().min(value.len());
            e.value[..n].copy_from_slice(&value[..n]);
        }
    }

    /// The size in bits of a mappable entry.
    pub fn bits(&self, index: u16, sub: u8) -> Option<u16> {
        self.get(index, sub).map(|v| v.len() as u16 * 8)
    }

    /// A master's write: the entry must exist, be writable and take exactly its size
    /// (a 4-byte expedited write may carry a shorter entry, CiA 301 allows the size to
    /// be unstated).
    pub fn download(&mut self, index: u16, sub: u8, data: &[u8], size_stated: bool) -> Result<(), u32> {
        let Some(e) = self.entries.get_mut(&(index, sub)) else {
            return Err(if self.entries.range((index, 0)..=(index, 255)).next().is_some() {
                abort::NO_SUBINDEX
            } else {
                abort::NO_OBJECT
            });
        };
        if !e.writable {
            return Err(abort::READ_ONLY);
        }
        let n = e.value.len();
        if data.len() < n || (size_stated && data.len() != n) {
            return Err(abort::LENGTH_MISMATCH);
        }
        e.value.copy_from_slice(&data[..n]);
        Ok(())
    }

    fn upload(&self, index: u16, sub: u8) -> Result<&[u8], u32> {
        self.get(index, sub).ok_or(if self.entries.range((index, 0)..=(index, 255)).next().is_some() {
            abort::NO_SUBINDEX
        } else {
            abort::NO_OBJECT
        })
    }
}

/// What a download asks beyond storing the value: the drive checks it (a PDO mapping
/// must name mappable objects, and can only change in PRE-OP).
pub trait DownloadCheck {
    fn check(&self, dict: &Dictionary, index: u16, sub: u8, data: &[u8]) -> Result<(), u32>;
}

/// Serve one mailbox message (header included); the reply, header included, or None
/// for a message that is not a CoE SDO request (ignored, as a drive does).
pub fn serve(request: &[u8], dict: &mut Dictionary, check: &dyn DownloadCheck, counter: &mut u8) -> Option<Vec<u8>> {
    if request.len() < 6 + 2 + 8 {
        return None;
    }
    let len = usize::from(u16::from_le_bytes([request[0], request[1]]));
    if request[5] & 0x0F != MAILBOX_COE || len < 10 || 6 + len > request.len() {
        return None;
    }
    let coe = u16::from_le_bytes([request[6], request[7]]);
    if coe >> 12 != COE_SDO_REQUEST {
        return None;
    }
    let sdo = &request[8..6 + len];
    let (command, index, sub) = (sdo[0], u16::from_le_bytes([sdo[1], sdo[2]]), sdo[3]);
    let mut reply = Vec::with_capacity(16);
    match command >> 5 {
        // Upload (read).
        2 if command & 0x10 == 0 => match dict.upload(index, sub) {
            Ok(v) if v.len() <= 4 => {
                reply.push(0x43 | (((4 - v.len()) as u8) << 2));
                push_address(&mut reply, index, sub);
                let mut data = [0u8; 4];
                data[..v.len()].copy_from_slice(v);
                reply.extend_from_slice(&data);
            }
            Ok(v) => {
                reply.push(0x41);
                push_address(&mut reply, index, sub);
                reply.extend_from_slice(&(v.len() as u32).to_le_bytes());
                reply.extend_from_slice(v);
            }
            Err(code) => push_abort(&mut reply, index, sub, code),
        },
        // Download (write), expedited or normal.
        1 if command & 0x10 == 0 => {
            let (data, size_stated): (&[u8], bool) = if command & 0x02 != 0 {
                let n = if command & 0x01 != 0 { 4 - usize::from((command >> 2) & 0x03) } else { 4 };
                (&sdo[4..4 + n], command & 0x01 != 0)
            } else {
                let n = u32::from_le_bytes([sdo[4], sdo[5], sdo[6], sdo[7]]) as usize;
                match sdo.get(8..8 + n) {
                    Some(d) => (d, true),
                    None => {
                        push_abort(&mut reply, index, sub, abort::LENGTH_MISMATCH);
                        return Some(frame(reply, counter));
                    }
                }
            };
            match check.check(dict, index, sub, data).and_then(|()| dict.download(index, sub, data, size_stated)) {
                Ok(()) => {
                    reply.push(0x60);
                    push_address(&mut reply, index, sub);
                    reply.extend_from_slice(&[0; 4]);
                }
                Err(code) => push_abort(&mut reply, index, sub, code),
            }
        }
        _ => push_abort(&mut reply, index, sub, abort::UNSUPPORTED_COMMAND),
    }
    Some(frame(reply, counter))
}

fn push_address(out: &mut Vec<u8>, index: u16, sub: u8) {
    out.extend_from_slice(&index.to_le_bytes());
    out.push(sub);
}

fn push_abort(out: &mut Vec<u8>, index: u16, sub: u8, code: u32) {
    out.clear();
    out.push(0x80);
    push_address(out, index, sub);
    out.extend_from_slice(&code.to_le_bytes());
}

/// Mailbox header (length, address 0, priority 0, CoE with the next counter 1..=7) and
/// CoE header (SDO response) around an SDO reply.
fn frame(sdo: Vec<u8>, counter: &mut u8) -> Vec<u8> {
    *counter = if *counter >= 7 { 1 } else { *counter + 1 };
    let len = (2 + sdo.len()) as u16;
    let mut out = Vec::with_capacity(8 + sdo.len());
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(&[0, 0, 0, MAILBOX_COE | (*counter << 4)]);
    out.extend_from_slice(&(COE_SDO_RESPONSE << 12).to_le_bytes());
    out.extend_from_slice(&sdo);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    struct AnyValue;
    impl DownloadCheck for AnyValue {
        fn check(&self, _: &Dictionary, _: u16, _: u8, _: &[u8]) -> Result<(), u32> {
            Ok(())
        }
    }

    fn request(sdo: &[u8]) -> Vec<u8> {
        let mut m = ((2 + sdo.len()) as u16).to_le_bytes().to_vec();
        m.extend_from_slice(&[0, 0, 0, MAILBOX_COE]);
        m.extend_from_slice(&(COE_SDO_REQUEST << 12).to_le_bytes());
        m.extend_from_slice(sdo);
        m.resize(128, 0);
        m
    }

    #[test]
    fn sdo_reads_writes_and_aborts_name_the_object() {
        let mut d = Dictionary::default();
        d.add(0x6060, 0, &[0], true);
        d.add(0x1018, 1, &0xFBu32.to_le_bytes(), false);
        let mut counter = 0;
        let r = serve(&request(&[0x40, 0x18, 0x10, 1, 0, 0, 0, 0]), &mut d, &AnyValue, &mut counter).unwrap();
        assert_eq!(&r[8..16], &[0x43, 0x18, 0x10, 1, 0xFB, 0, 0, 0]);
        // A 1-byte expedited write, then read back.
        let r = serve(&request(&[0x2F, 0x60, 0x60, 0, 9, 0, 0, 0]), &mut d, &AnyValue, &mut counter).unwrap();
        assert_eq!(r[8], 0x60);
        assert_eq!(d.get(0x6060, 0), Some(&[9u8][..]));
        // Read-only, missing object, missing subindex, wrong size.
        let abort_of = |r: Vec<u8>| (r[8], u32::from_le_bytes([r[12], r[13], r[14], r[15]]));
        let w = [0x23, 0x18, 0x10, 1, 0, 0, 0, 0];
        assert_eq!(abort_of(serve(&request(&w), &mut d, &AnyValue, &mut counter).unwrap()), (0x80, abort::READ_ONLY));
        let r = serve(&request(&[0x40, 0x00, 0x20, 0, 0, 0, 0, 0]), &mut d, &AnyValue, &mut counter).unwrap();
        assert_eq!(abort_of(r), (0x80, abort::NO_OBJECT));
        let r = serve(&request(&[0x40, 0x18, 0x10, 9, 0, 0, 0, 0]), &mut d, &AnyValue, &mut counter).unwrap();
        assert_eq!(abort_of(r), (0x80, abort::NO_SUBINDEX));
        let r = serve(&request(&[0x2B, 0x60, 0x60, 0, 9, 0, 0, 0]), &mut d, &AnyValue, &mut counter).unwrap();
        assert_eq!(abort_of(r), (0x80, abort::LENGTH_MISMATCH));
    }
}
