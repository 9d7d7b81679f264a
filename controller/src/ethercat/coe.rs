//! The CoE mailbox server of an emulated SubDevice: SDO uploads and downloads (expedited, and
//! a normal upload response when it fits) against its object dictionary, and an abort with
//! the dictionary's code when they fail (ETG.1000.6 §5.6.2).

use super::od::{Abort, Dictionary};

/// Mailbox type of CoE.
const COE: u8 = 3;
/// CoE services.
const SDO_REQUEST: u16 = 2;
const SDO_RESPONSE: u16 = 3;

/// Answers the mailbox `request` (the whole SM0 buffer) into `answer` (the SM1 buffer); false
/// when it is no request this server answers (another protocol, a broken header): the mailbox
/// stays empty, as a device that drops it.
pub fn answer(od: &mut Dictionary, request: &[u8], pre_op: bool, answer: &mut [u8]) -> bool {
    if request.len() < 16 || answer.len() < 16 {
        return false;
    }
    let len = usize::from(u16::from_le_bytes([request[0], request[1]]));
    let kind = request[5] & 0x0F;
    let counter = request[5] & 0x70;
    let service = u16::from_le_bytes([request[6], request[7]]) >> 12;
    if kind != COE || service != SDO_REQUEST || len < 10 || len + 6 > request.len() {
        return false;
    }
    let cmd = request[8];
    let index = u16::from_le_bytes([request[9], request[10]]);
    let sub = request[11];
    let ccs = cmd >> 5;
    let complete = cmd & 0x10 != 0;
    answer.fill(0);
    answer[5] = COE | counter;
    answer[9..11].copy_from_slice(&index.to_le_bytes());
    answer[11] = sub;
    let result = if complete {
        Err(Abort(0x0601_0000)) // complete access is not supported (the SII says so)
    } else {
        match ccs {
            // Initiate download: expedited, or normal with the size and data following.
            1 => download(od, &request[..len + 6], index, sub, pre_op),
            // Initiate upload.
            2 => od.upload(index, sub).map(|(v, n)| {
                let n = n.max(1);
                answer[8] = 0x40 | 0x02 | 0x01 | ((4 - n) << 2);
                answer[12..16].copy_from_slice(&v.to_le_bytes());
                0
            }),
            _ => Err(Abort(0x0504_0001)), // command specifier not valid
        }
    };
    let service = match result {
        Ok(_) if ccs == 1 => {
            answer[8] = 0x60;
            SDO_RESPONSE
        }
        Ok(_) => SDO_RESPONSE,
        Err(Abort(code)) => {
            answer[8] = 0x80;
            answer[12..16].copy_from_slice(&code.to_le_bytes());
            SDO_REQUEST
        }
    };
    answer[0..2].copy_from_slice(&10u16.to_le_bytes());
    answer[6..8].copy_from_slice(&(service << 12).to_le_bytes());
    true
}

fn download(
    od: &mut Dictionary,
    req: &[u8],
    index: u16,
    sub: u8,
    pre_op: bool,
) -> Result<u8, Abort> {
    let cmd = req[8];
    let data: &[u8] = if cmd & 0x02 != 0 {
        let n = if cmd & 0x01 != 0 {
            4 - usize::from((cmd >> 2) & 3)
        } else {
            4
        };
        &req[12..12 + n]
    } else {
        if req.len() < 16 {
            return Err(Abort::LENGTH);
        }
        let size = u32::from_le_bytes([req[12], req[13], req[14], req[15]]) as usize;
        if 16 + size > req.len() {
            return Err(Abort::LENGTH);
        }
        &req[16..16 + size]
    };
    od.download(index, sub, data, pre_op).map(|()| 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ethercat::od::Access;

    fn request(cmd: u8, index: u16, sub: u8, data: [u8; 4]) -> Vec<u8> {
        let mut r = vec![0u8; 128];
        r[0] = 10;
        r[5] = COE | 0x20;
        r[6..8].copy_from_slice(&(SDO_REQUEST << 12).to_le_bytes());
        r[8] = cmd;
        r[9..11].copy_from_slice(&index.to_le_bytes());
        r[11] = sub;
        r[12..16].copy_from_slice(&data);
        r
    }

    #[test]
    fn uploads_downloads_and_aborts_answer_as_a_drive_does() {
        let mut od = Dictionary::default();
        od.add(0x6060, 0, 8, Access::Rw, true);
        od.add(0x6041, 0, 16, Access::Ro, true);
        od.set(0x6041, 0, 0x0250);
        let mut a = vec![0u8; 128];
        // Expedited upload of 2 bytes: 0x4B, the value, the counter echoed.
        assert!(answer(
            &mut od,
            &request(0x40, 0x6041, 0, [0; 4]),
            true,
            &mut a
        ));
        assert_eq!(
            (a[5], a[8], &a[12..14]),
            (COE | 0x20, 0x4B, &[0x50, 0x02][..])
        );
        assert_eq!(u16::from_le_bytes([a[6], a[7]]) >> 12, SDO_RESPONSE);
        // Expedited download of 1 byte (0x2F), read back.
        assert!(answer(
            &mut od,
            &request(0x2F, 0x6060, 0, [10, 0, 0, 0]),
            true,
            &mut a
        ));
        assert_eq!(a[8], 0x60);
        assert_eq!(od.get(0x6060, 0), 10);
        // A read-only object written, an unknown one read: aborts with their codes.
        assert!(answer(
            &mut od,
            &request(0x2B, 0x6041, 0, [1, 0, 0, 0]),
            true,
            &mut a
        ));
        assert_eq!(
            (a[8], u32::from_le_bytes([a[12], a[13], a[14], a[15]])),
            (0x80, Abort::READ_ONLY.0)
        );
        assert!(answer(
            &mut od,
            &request(0x40, 0x7777, 0, [0; 4]),
            true,
            &mut a
        ));
        assert_eq!(
            u32::from_le_bytes([a[12], a[13], a[14], a[15]]),
            Abort::NO_OBJECT.0
        );
        // Not CoE, or cut short: no answer.
        let mut eoe = request(0x40, 0x6041, 0, [0; 4]);
        eoe[5] = 2;
        assert!(!answer(&mut od, &eoe, true, &mut a));
        assert!(!answer(&mut od, &[0u8; 8], true, &mut a));
    }
}
