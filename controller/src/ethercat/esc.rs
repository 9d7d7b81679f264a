//! One emulated EtherCAT SubDevice controller (ESC): the register and process memory a
//! MainDevice reaches with datagrams, and what a real ESC does on its own when they arrive:
//! the AL state machine (0x0120 → 0x0130), the SII EEPROM interface (0x0502..0x050F), the
//! sync managers' mailbox handshake (a write that fills SM0 is a CoE request, its answer
//! fills SM1 until read), FMMUs mapping the logical process image onto SM2 and SM3, and the
//! process-data watchdog (100 ms, a real ESC's default) that drops it out of OP; and a
//! distributed clock (64-bit, with SYNC0): a local clock the chain sets as each frame passes,
//! the receive times a broadcast write of 0x0900 latches, the system time (local + the offset
//! at 0x0920) that a write of 0x0910 corrects, and the SYNC0 start and cycle the MainDevice
//! sets.

use super::coe;
use super::od::Dictionary;
use super::sii::{self, Identity};

/// Register and process memory, bytes (registers below 0x1000, process RAM above).
pub const MEM: usize = 0x2000;

/// AL states (0x0130 bits 0..3).
pub mod al {
    /// INIT.
    pub const INIT: u8 = 1;
    /// PRE-OP.
    pub const PRE_OP: u8 = 2;
    /// SAFE-OP.
    pub const SAFE_OP: u8 = 4;
    /// OP.
    pub const OP: u8 = 8;
    /// The error flag (0x0130 bit 4).
    pub const ERROR: u8 = 0x10;
    /// AL status codes (0x0134).
    pub const INVALID_TRANSITION: u16 = 0x0011;
    /// The outputs' sync manager does not match the mapping.
    pub const INVALID_OUTPUTS: u16 = 0x001D;
    /// The inputs' sync manager does not match the mapping.
    pub const INVALID_INPUTS: u16 = 0x001E;
    /// The process-data watchdog expired.
    pub const WATCHDOG: u16 = 0x001B;
}

/// How long the outputs may go without a write in OP before the ESC leaves it, s.
pub const WATCHDOG_S: f64 = 0.1;

/// An emulated ESC with its SII image and object dictionary.
pub struct Esc {
    mem: Vec<u8>,
    sii: Vec<u16>,
    /// The CoE objects behind the mailbox and the process image.
    pub od: Dictionary,
    /// Is it the last of the chain (its port 1 open)?
    pub last: bool,
    /// Seconds since the last write of its outputs.
    since_outputs_s: f64,
    /// A new outputs image arrived since the application last took it.
    fresh: bool,
    /// Datagrams addressed to it so far.
    pub datagrams: u64,
    /// Its local clock, ns, as of the frame passing it.
    pub now_ns: u64,
}

/// DC registers.
mod dc {
    /// Receive times of ports 0..3 (u32 each), latched by a write here.
    pub const PORT_TIMES: usize = 0x0900;
    /// System time (u64): read, local + offset; written, the reference's time to follow.
    pub const SYSTEM_TIME: usize = 0x0910;
    /// Local time when the latch frame arrived (u64).
    pub const RECEIVE_TIME: usize = 0x0918;
    /// System time offset (i64).
    pub const OFFSET: usize = 0x0920;
    /// System time difference (u32: bit 31 set when the local copy was ahead).
    pub const DIFFERENCE: usize = 0x092C;
    /// Cyclic unit activation (bit 0 cyclic operation, bit 1 SYNC0).
    pub const ACTIVATION: usize = 0x0981;
    /// SYNC0 start, system time (u64).
    pub const START: usize = 0x0990;
    /// SYNC0 cycle, ns (u32).
    pub const CYCLE: usize = 0x09A0;
}

impl Esc {
    /// An ESC in INIT with `id` and `name` in its SII and `od` behind its mailbox.
    pub fn new(id: Identity, name: &str, od: Dictionary) -> Esc {
        let mut e = Esc {
            mem: vec![0; MEM],
            sii: sii::image(&id, name),
            od,
            last: true,
            since_outputs_s: 0.0,
            fresh: false,
            datagrams: 0,
            now_ns: 0,
        };
        // Features: DC supported, 64-bit, enhanced DC sync (SYNC0 and the cyclic unit).
        e.mem[0x0008..0x000A].copy_from_slice(&0x010Cu16.to_le_bytes());
        e.mem[0x0000] = 0x11; // type
        e.mem[0x0001] = 0x01; // revision
        e.mem[0x0004] = 8; // FMMUs
        e.mem[0x0005] = 8; // sync managers
        e.mem[0x0006] = 8; // process RAM, KiB
        e.set_al(al::INIT, 0);
        e.mem[0x0502..0x0504].copy_from_slice(&0x0040u16.to_le_bytes());
        e
    }

    /// The AL state (without the error flag) and whether the error flag is set.
    pub fn al_state(&self) -> (u8, bool) {
        let s = self.mem[0x0130];
        (s & 0x0F, s & al::ERROR != 0)
    }

    /// The AL status code.
    pub fn al_code(&self) -> u16 {
        u16::from_le_bytes([self.mem[0x0134], self.mem[0x0135]])
    }

    fn set_al(&mut self, state: u8, code: u16) {
        self.mem[0x0130] = state | if code != 0 { al::ERROR } else { 0 };
        self.mem[0x0131] = 0;
        self.mem[0x0134..0x0136].copy_from_slice(&code.to_le_bytes());
    }

    /// Drops it out of OP as its application or watchdog would: SAFE-OP with an error code.
    pub fn fall_to_safe_op(&mut self, code: u16) {
        if self.al_state().0 == al::OP {
            self.set_al(al::SAFE_OP, code);
        }
    }

    fn station(&self) -> u16 {
        u16::from_le_bytes([self.mem[0x0010], self.mem[0x0011]])
    }

    /// The DL status: link on port 0, and on port 1 unless it ends the chain.
    fn dl_status(&self) -> u16 {
        0x0003 | 0x0010 | if self.last { 0 } else { 0x0020 }
    }

    /// Reads `out.len()` bytes at `at` (as a datagram reads them, side effects included).
    pub fn read(&mut self, at: usize, out: &mut [u8]) {
        let dl = self.dl_status().to_le_bytes();
        self.mem[0x0110..0x0112].copy_from_slice(&dl);
        let end = (at + out.len()).min(MEM);
        if at < dc::SYSTEM_TIME + 8 && end > dc::SYSTEM_TIME {
            let t = self.system_time().to_le_bytes();
            self.mem[dc::SYSTEM_TIME..dc::SYSTEM_TIME + 8].copy_from_slice(&t);
        }
        if at < end {
            out[..end - at].copy_from_slice(&self.mem[at..end]);
        }
        // Reading the last byte of SM1's buffer empties the mailbox.
        let (start, len) = self.sm(1);
        if len > 0 && at < start + len && end >= start + len {
            self.mem[0x080D] &= !0x08;
        }
    }

    /// Writes `data` at `at`, with a real ESC's reactions.
    pub fn write(&mut self, at: usize, data: &[u8]) {
        let end = (at + data.len()).min(MEM);
        if at >= end {
            return;
        }
        // The sync managers' status and PDI control bytes are the ESC's own.
        let keep: Vec<(usize, u8)> = (0..8)
            .flat_map(|n| [0x0805 + 8 * n, 0x0807 + 8 * n])
            .filter(|&r| r >= at && r < end)
            .map(|r| (r, self.mem[r]))
            .collect();
        let ro = |r: usize| {
            (0x0000..0x0010).contains(&r)
                || (0x0110..0x0112).contains(&r)
                || (0x0130..0x0136).contains(&r)
        };
        for (k, &b) in data[..end - at].iter().enumerate() {
            if !ro(at + k) {
                self.mem[at + k] = b;
            }
        }
        for (r, b) in keep {
            self.mem[r] = b;
        }
        if at <= 0x0120 && end > 0x0120 {
            self.al_control(self.mem[0x0120]);
        }
        if at <= dc::PORT_TIMES && end > dc::PORT_TIMES {
            self.latch_receive_times();
        }
        if at <= dc::SYSTEM_TIME && end >= dc::SYSTEM_TIME + 8 {
            self.follow(self.u64_at(dc::SYSTEM_TIME));
        }
        if at <= 0x0502 && end > 0x0503 {
            self.sii_command();
        }
        let (start, len) = self.sm(0);
        if len > 0 && at < start + len && end >= start + len && self.al_state().0 != al::INIT {
            self.mailbox(start, len);
        }
        let (start, len) = self.sm(2);
        if len > 0 && at < start + len && end > start {
            self.since_outputs_s = 0.0;
            self.fresh = true;
        }
    }

    fn u64_at(&self, r: usize) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.mem[r..r + 8]);
        u64::from_le_bytes(b)
    }

    /// The DC system time, ns: the local clock plus the offset the MainDevice set.
    pub fn system_time(&self) -> u64 {
        self.now_ns.wrapping_add(self.u64_at(dc::OFFSET))
    }

    /// The latch frame: the ports' receive times (an emulated chain passes a frame at once,
    /// so every open port's time is the same) and the local receive time.
    fn latch_receive_times(&mut self) {
        let t = self.now_ns as u32;
        let open = if self.last { 1 } else { 2 };
        for p in 0..4 {
            let v = if p < open { t } else { 0 };
            let r = dc::PORT_TIMES + 4 * p;
            self.mem[r..r + 4].copy_from_slice(&v.to_le_bytes());
        }
        let now = self.now_ns.to_le_bytes();
        self.mem[dc::RECEIVE_TIME..dc::RECEIVE_TIME + 8].copy_from_slice(&now);
    }

    /// The reference's system time written: the difference goes to 0x092C and the offset
    /// takes it up at once (a real ESC's loop filters it; the emulated clocks do not drift).
    fn follow(&mut self, reference: u64) {
        let diff = reference.wrapping_sub(self.system_time()) as i64;
        let magnitude = diff.unsigned_abs().min(0x7FFF_FFFF) as u32;
        let word = magnitude | if diff < 0 { 1 << 31 } else { 0 };
        self.mem[dc::DIFFERENCE..dc::DIFFERENCE + 4].copy_from_slice(&word.to_le_bytes());
        let offset = self.u64_at(dc::OFFSET).wrapping_add(diff as u64);
        self.mem[dc::OFFSET..dc::OFFSET + 8].copy_from_slice(&offset.to_le_bytes());
    }

    /// The first SYNC0 event after local time `after_ns`, in local time, while the cyclic
    /// unit runs SYNC0 (with its cycle, ns).
    pub fn next_sync0(&self, after_ns: u64) -> Option<(u64, u64)> {
        let on = self.mem[dc::ACTIVATION] & 0x03 == 0x03;
        let c = dc::CYCLE;
        let cycle = u64::from(u32::from_le_bytes([
            self.mem[c],
            self.mem[c + 1],
            self.mem[c + 2],
            self.mem[c + 3],
        ]));
        if !on || cycle == 0 {
            return None;
        }
        let after = after_ns.wrapping_add(self.u64_at(dc::OFFSET));
        let start = self.u64_at(dc::START);
        // How long after `after` (system time) the next event comes, 1 to a cycle or up to
        // the start; added in local time, so the event is never before the time asked,
        // however the registers wrap.
        let wait = if after < start {
            start - after
        } else {
            cycle - (after - start) % cycle
        };
        after_ns.checked_add(wait).map(|at| (at, cycle))
    }

    /// Sync manager `n`'s buffer (start, length) if enabled.
    /// One that reaches past the ESC's memory is not enabled (a real ESC refuses such a
    /// configuration; the emulator must not index past its memory).
    fn sm(&self, n: usize) -> (usize, usize) {
        let r = 0x0800 + 8 * n;
        let start = u16::from_le_bytes([self.mem[r], self.mem[r + 1]]) as usize;
        let len = u16::from_le_bytes([self.mem[r + 2], self.mem[r + 3]]) as usize;
        if self.mem[r + 6] & 0x01 != 0 && start + len <= MEM {
            (start, len)
        } else {
            (0, 0)
        }
    }

    fn al_control(&mut self, ctl: u8) {
        let (now, error) = self.al_state();
        let want = ctl & 0x0F;
        let ack = ctl & 0x10 != 0;
        if error && !ack && want > now {
            return; // an error must be acknowledged before going up
        }
        let code = if error && !ack { self.al_code() } else { 0 };
        let allowed = match want {
            al::INIT => true,
            al::PRE_OP => now != al::INIT || self.sm(0).1 > 0 && self.sm(1).1 > 0,
            al::SAFE_OP => now == al::PRE_OP || now == al::SAFE_OP || now == al::OP,
            al::OP => now == al::SAFE_OP || now == al::OP,
            _ => false,
        };
        if !allowed {
            self.set_al(now, al::INVALID_TRANSITION);
            return;
        }
        if want == al::SAFE_OP && now == al::PRE_OP {
            if let Some(c) = self.check_process_data() {
                self.set_al(al::PRE_OP, c);
                return;
            }
        }
        if want == al::OP && now != al::OP {
            self.since_outputs_s = 0.0;
        }
        self.set_al(want, code);
    }

    /// The outputs' and inputs' sync managers must hold the mapped images.
    fn check_process_data(&self) -> Option<u16> {
        let out = self.od.image_len(true);
        let inp = self.od.image_len(false);
        let (s2, l2) = self.sm(2);
        let (s3, l3) = self.sm(3);
        if out > 0 && (l2 != out || s2 != usize::from(sii::layout::OUTPUTS)) {
            return Some(al::INVALID_OUTPUTS);
        }
        if inp > 0 && (l3 != inp || s3 != usize::from(sii::layout::INPUTS)) {
            return Some(al::INVALID_INPUTS);
        }
        None
    }

    /// 0x0502 written: a read command loads 8 bytes at the word address into 0x0508, a write
    /// command stores the word at 0x0508. Never busy: the emulated EEPROM answers at once.
    fn sii_command(&mut self) {
        let ctl = u16::from_le_bytes([self.mem[0x0502], self.mem[0x0503]]);
        let addr = u16::from_le_bytes([self.mem[0x0504], self.mem[0x0505]]) as usize;
        if ctl & 0x0100 != 0 {
            for k in 0..4 {
                let w = self.sii.get(addr + k).copied().unwrap_or(0xFFFF);
                self.mem[0x0508 + 2 * k..0x050A + 2 * k].copy_from_slice(&w.to_le_bytes());
            }
        } else if ctl & 0x0200 != 0 {
            let w = u16::from_le_bytes([self.mem[0x0508], self.mem[0x0509]]);
            if let Some(x) = self.sii.get_mut(addr) {
                *x = w;
            }
        }
        // Idle, 8-byte reads, no error.
        self.mem[0x0502..0x0504].copy_from_slice(&0x0040u16.to_le_bytes());
    }

    /// SM0 filled: answers the CoE request into SM1 and marks it full.
    fn mailbox(&mut self, start: usize, len: usize) {
        let (istart, ilen) = self.sm(1);
        if ilen == 0 {
            return;
        }
        let request = self.mem[start..start + len].to_vec();
        let pre_op = self.al_state().0 == al::PRE_OP;
        let mut answer = vec![0u8; ilen];
        if coe::answer(&mut self.od, &request, pre_op, &mut answer) {
            self.mem[istart..istart + ilen].copy_from_slice(&answer);
            self.mem[0x080D] |= 0x08;
        }
    }

    /// The process-data clock: `dt` of emulator time passed. In OP, outputs that stopped
    /// coming for [`WATCHDOG_S`] drop it to SAFE-OP with the watchdog's code (a SubDevice
    /// without outputs has no watchdog).
    pub fn tick(&mut self, dt: f64) {
        self.since_outputs_s += dt;
        // The watchdog guards outputs: a SubDevice without any (a sensor) has none to expire.
        let has_outputs = self.sm(2).1 > 0;
        if has_outputs && self.al_state().0 == al::OP && self.since_outputs_s > WATCHDOG_S {
            self.set_al(al::SAFE_OP, al::WATCHDOG);
        }
    }

    /// The outputs image, once per write (`None` until a new one came, or outside OP).
    pub fn take_outputs(&mut self) -> bool {
        let fresh = std::mem::take(&mut self.fresh) && self.al_state().0 == al::OP;
        if fresh {
            let (s, l) = self.sm(2);
            let image = self.mem[s..s + l].to_vec();
            self.od.take_outputs(&image);
        }
        fresh
    }

    /// Writes the inputs image from the dictionary.
    pub fn put_inputs(&mut self) {
        let (s, l) = self.sm(3);
        if l > 0 {
            let mut image = vec![0u8; l];
            self.od.put_inputs(&mut image);
            self.mem[s..s + l].copy_from_slice(&image);
        }
    }

    /// FMMU `k` if enabled: (logical start, length, physical start, reads, writes).
    fn fmmu(&self, k: usize) -> Option<(u32, usize, usize, bool, bool)> {
        let r = 0x0600 + 16 * k;
        let m = &self.mem[r..r + 16];
        if m[12] & 1 == 0 {
            return None;
        }
        let log = u32::from_le_bytes([m[0], m[1], m[2], m[3]]);
        let len = u16::from_le_bytes([m[4], m[5]]) as usize;
        let phys = u16::from_le_bytes([m[8], m[9]]) as usize;
        Some((log, len, phys, m[11] & 1 != 0, m[11] & 2 != 0))
    }

    /// One datagram: command, address, data; its working counter incremented as this ESC
    /// would. `adp` is the position/station field as it arrives (auto-increment commands
    /// change it for the next device).
    pub fn datagram(
        &mut self,
        cmd: u8,
        adp: &mut u16,
        ado: u16,
        logical: u32,
        data: &mut [u8],
        wkc: &mut u16,
    ) {
        use super::cmd as c;
        let at = usize::from(ado);
        let mine_pos = *adp == 0;
        let mine_fixed = *adp == self.station();
        let mut touched = true;
        match cmd {
            c::APRD | c::FPRD if (cmd == c::APRD && mine_pos) || (cmd == c::FPRD && mine_fixed) => {
                self.read(at, data);
                *wkc = wkc.wrapping_add(1);
            }
            c::APWR | c::FPWR if (cmd == c::APWR && mine_pos) || (cmd == c::FPWR && mine_fixed) => {
                self.write(at, data);
                *wkc = wkc.wrapping_add(1);
            }
            c::BRD => {
                let mut mine = vec![0u8; data.len()];
                self.read(at, &mut mine);
                for (d, m) in data.iter_mut().zip(mine) {
                    *d |= m;
                }
                *wkc = wkc.wrapping_add(1);
            }
            c::BWR => {
                self.write(at, data);
                *wkc = wkc.wrapping_add(1);
            }
            c::FRMW => {
                if mine_fixed {
                    self.read(at, data);
                } else {
                    self.write(at, data);
                }
                *wkc = wkc.wrapping_add(1);
            }
            c::LRD | c::LWR | c::LRW => self.logical(cmd, logical, data, wkc),
            _ => touched = false,
        }
        if touched && (mine_fixed || mine_pos || matches!(cmd, c::BRD | c::BWR)) {
            self.datagrams += 1;
        }
        if matches!(
            cmd,
            c::APRD | c::APWR | c::APRW | c::ARMW | c::BRD | c::BWR | c::BRW
        ) {
            *adp = adp.wrapping_add(1);
        }
    }

    /// A logical datagram through the enabled FMMUs: +1 for a read, +2 for a write.
    fn logical(&mut self, cmd: u8, addr: u32, data: &mut [u8], wkc: &mut u16) {
        use super::cmd as c;
        let (mut read, mut wrote) = (false, false);
        for k in 0..8 {
            let Some((log, len, phys, r, w)) = self.fmmu(k) else {
                continue;
            };
            let lo = addr.max(log);
            let hi = (u64::from(addr) + data.len() as u64).min(u64::from(log) + len as u64);
            if u64::from(lo) >= hi {
                continue;
            }
            let n = (hi - u64::from(lo)) as usize;
            let d = (lo - addr) as usize;
            let p = phys + (lo - log) as usize;
            if w && cmd != c::LRD {
                let chunk = data[d..d + n].to_vec();
                self.write(p, &chunk);
                wrote = true;
            }
            if r && cmd != c::LWR {
                let mut chunk = vec![0u8; n];
                self.read(p, &mut chunk);
                data[d..d + n].copy_from_slice(&chunk);
                read = true;
            }
        }
        *wkc = wkc.wrapping_add(u16::from(read) + 2 * u16::from(wrote));
    }
}
