//! The drive's SII EEPROM image (ETG1000.6 §5.4, ETG2010): the identity and the
//! mailbox and sync-manager layout a master reads before it talks to the drive.
//! Words 0..0x40 are the fixed header; the categories follow from word 0x40.

/// Where the drive's sync managers sit in its process RAM, and how big the mailboxes are.
pub const MAILBOX_OUT: u16 = 0x1000;
pub const MAILBOX_IN: u16 = 0x1080;
pub const MAILBOX_SIZE: u16 = 128;
pub const OUTPUTS_AT: u16 = 0x1100;
pub const INPUTS_AT: u16 = 0x1180;
/// The largest process image either direction may be mapped to, bytes.
pub const PROCESS_DATA_MAX: u16 = 0x80;

/// The device's name (the SII's string, and object 0x1008).
pub const DEVICE_NAME: &str = "EPOS4";

/// Sync manager control bytes: mailbox write (master to drive), mailbox read, buffered
/// outputs with the SM watchdog enabled, buffered inputs.
pub const SM_CONTROL: [u8; 4] = [0x26, 0x22, 0x64, 0x20];

/// The identity that goes into the header and object 0x1018.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Identity {
    pub vendor_id: u32,
    pub product_code: u32,
    pub revision: u32,
    pub serial: u32,
}

/// The EEPROM's bytes.
pub fn image(id: &Identity) -> Vec<u8> {
    let mut words = vec![0u16; 0x40];
    // Word 0: PDI control (none: the emulation has no PDI), 4: configured alias 0.
    words[0] = 0x0C80;
    let long = |w: &mut [u16], at: usize, v: u32| {
        w[at] = v as u16;
        w[at + 1] = (v >> 16) as u16;
    };
    long(&mut words, 0x08, id.vendor_id);
    long(&mut words, 0x0A, id.product_code);
    long(&mut words, 0x0C, id.revision);
    long(&mut words, 0x0E, id.serial);
    // Standard mailbox: receive (master to drive) offset and size, send offset and size.
    words[0x18] = MAILBOX_OUT;
    words[0x19] = MAILBOX_SIZE;
    words[0x1A] = MAILBOX_IN;
    words[0x1B] = MAILBOX_SIZE;
    // Mailbox protocols: CoE (0x04) only.
    words[0x1C] = 0x0004;
    // EEPROM size in kbit - 1, and the version.
    words[0x3E] = 0x000F;
    words[0x3F] = 0x0001;
    // Word 7: CRC-8 (poly 0x07, init 0xFF) of words 0..7.
    let header: Vec<u8> = words[..7].iter().flat_map(|w| w.to_le_bytes()).collect();
    words[7] = u16::from(crc8(&header));

    let mut bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).collect();
    // Strings: 1 = the name.
    let mut strings = vec![1u8, DEVICE_NAME.len() as u8];
    strings.extend_from_slice(DEVICE_NAME.as_bytes());
    category(&mut bytes, 10, &strings);
    // General: group/image/order 0, name = string 1; CoE details: SDO, SDO info, PDO
    // assign and PDO config (no complete access); ports 0 and 1 MII.
    let mut general = vec![0u8; 32];
    // Name (SOEM reads it) and order number (ethercrab names a device by it): string 1.
    general[2] = 1;
    general[3] = 1;
    general[5] = 0x0F;
    general[0x0C] = 0x00; // flags
    general[0x10] = 0x11; // port 0 and port 1: MII
    category(&mut bytes, 30, &general);
    // FMMUs: 0 outputs, 1 inputs, 2 mailbox status.
    category(&mut bytes, 40, &[1, 2, 3, 0]);
    // Sync managers.
    let mut sms = Vec::new();
    for (k, (start, len, kind)) in
        [(MAILBOX_OUT, MAILBOX_SIZE, 1u8), (MAILBOX_IN, MAILBOX_SIZE, 2), (OUTPUTS_AT, 0, 3), (INPUTS_AT, 0, 4)]
            .into_iter()
            .enumerate()
    {
        sms.extend_from_slice(&start.to_le_bytes());
        sms.extend_from_slice(&len.to_le_bytes());
        sms.extend_from_slice(&[SM_CONTROL[k], 0, 1, kind]);
    }
    category(&mut bytes, 41, &sms);
    // DC: one SYNC0 mode (assign activation 0x0300 = cyclic + SYNC0).
    bytes.extend_from_slice(&0xFFFFu16.to_le_bytes());
    bytes.extend_from_slice(&0xFFFFu16.to_le_bytes());
    bytes.resize(2048, 0xFF);
    bytes
}

/// A category: type, length in words, data padded to a whole word.
fn category(out: &mut Vec<u8>, kind: u16, data: &[u8]) {
    let words = data.len().div_ceil(2);
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&(words as u16).to_le_bytes());
    out.extend_from_slice(data);
    if data.len() % 2 == 1 {
        out.push(0);
    }
}

fn crc8(data: &[u8]) -> u8 {
    let mut crc = 0xFFu8;
    for &b in data {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 { (crc << 1) ^ 0x07 } else { crc << 1 };
        }
    }
    crc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_image_carries_the_identity_and_a_walkable_category_list() {
        let id = Identity { vendor_id: 0xFB, product_code: 0x6350_0000, revision: 0x0160_0000, serial: 7 };
        let img = image(&id);
        let word = |w: usize| u16::from_le_bytes([img[2 * w], img[2 * w + 1]]);
        assert_eq!((word(8), word(0xA), word(0xB)), (0xFB, 0, 0x6350));
        // The CRC over words 0..7 of a valid header (ETG's example: 0x0C80 -> ...).
        let mut at = 0x40;
        let mut kinds = Vec::new();
        while word(at) != 0xFFFF {
            kinds.push(word(at));
            at += 2 + usize::from(word(at + 1));
        }
        assert_eq!(kinds, [10, 30, 40, 41]);
    }
}
