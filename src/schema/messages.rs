//! Log message layouts: ROS 2 `ros2msg` schemas, CDR-encoded (XCDR1, little endian).
//!
//! Every message is fixed-size and every field sits at a fixed offset, so decoding is a handful
//! of `from_le_bytes` calls and needs no generic CDR engine. CDR aligns each primitive to its own
//! size relative to the end of the 4-byte encapsulation header; the layouts below are ordered so
//! that no padding is ever needed (8-byte fields first, 4-byte fields last). The same bytes are
//! produced and read by Python `mcap-ros2-support`, Foxglove and ROS 2 recorders.

/// CDR encapsulation header: representation id CDR_LE (0x0001), options 0.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Size of the encapsulation header that precedes each message body.
pub const CDR_HEADER_LEN: usize = 4;
/// MCAP schema encoding of our message definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// MCAP channel message encoding.
pub const MESSAGE_ENCODING: &str = "cdr";
/// MCAP profile written in the header of our logs.
pub const PROFILE: &str = "ros2";
/// Name of the MCAP metadata record that describes the log.
pub const LOG_METADATA_NAME: &str = "rinspipe.log";
/// Version of the log format described here (metadata key `rinspipe.log_format`).
pub const LOG_FORMAT_VERSION: &str = "1";

/// Why a message body could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("message is {got} bytes, layout {schema} needs {want}")]
    Short { schema: &'static str, got: usize, want: usize },
    #[error("message is {got} bytes, layout {schema} is fixed at {want}")]
    Long { schema: &'static str, got: usize, want: usize },
    #[error("encapsulation header {0:02x?} is not CDR_LE (00 01 00 00)")]
    Encapsulation([u8; 4]),
    #[error("sequence number {0} exceeds i64::MAX")]
    Sequence(u64),
}

/// One message kind: its schema name, definition text and fixed body size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageKind {
    pub schema_name: &'static str,
    pub definition: &'static str,
    /// Body size after the encapsulation header, bytes.
    pub body_len: usize,
}

impl MessageKind {
    /// Total encoded size including the encapsulation header.
    pub const fn encoded_len(&self) -> usize {
        CDR_HEADER_LEN + self.body_len
    }
}

pub const IMU_INCREMENT: MessageKind = MessageKind {
    schema_name: "rinspipe_msgs/msg/ImuIncrement",
    definition: include_str!("../../schemas/msg/ImuIncrement.msg"),
    body_len: 68,
};
pub const TURNTABLE_ANGLE: MessageKind = MessageKind {
    schema_name: "rinspipe_msgs/msg/TurntableAngle",
    definition: include_str!("../../schemas/msg/TurntableAngle.msg"),
    body_len: 44,
};
pub const NAV_STATE: MessageKind = MessageKind {
    schema_name: "rinspipe_msgs/msg/NavState",
    definition: include_str!("../../schemas/msg/NavState.msg"),
    body_len: 112,
};

/// IMU status bits (`ImuIncrement.status`), as the IMU reports them.
pub mod imu_status {
    /// The IMU flags its own data as invalid (built-in test failed).
    pub const INVALID: u32 = 1 << 0;
    /// The IMU reports a saturated gyro channel.
    pub const GYRO_SATURATED: u32 = 1 << 1;
    /// The IMU reports a saturated accelerometer channel.
    pub const ACCEL_SATURATED: u32 = 1 << 2;
}

/// Turntable status bits (`TurntableAngle.status`).
pub mod turntable_status {
    /// The turntable is commanded to move / is moving.
    pub const MOVING: u32 = 1 << 0;
    /// The turntable is stopped and settled at a commanded position.
    pub const STOPPED: u32 = 1 << 1;
    /// `rate_radps` holds a measured rate (else it is absent).
    pub const RATE_VALID: u32 = 1 << 2;
    /// `commanded_angle_rad` holds the commanded stop position (else it is absent).
    pub const COMMANDED_VALID: u32 = 1 << 3;
}

/// Navigation-state status bits (`NavState.status`).
pub mod nav_status {
    /// `v_enu_mps` is valid.
    pub const VELOCITY_VALID: u32 = 1 << 0;
    /// `roll_deg`, `pitch_deg`, `heading_deg` are valid.
    pub const ATTITUDE_VALID: u32 = 1 << 1;
    /// `horizontal_std_m` / `vertical_std_m` are valid.
    pub const STD_VALID: u32 = 1 << 2;
}

/// IMU increments over the interval that ends at `t_ns`, in the IMU frame (right-forward-up).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuIncrement {
    pub t_ns: i64,
    pub seq: u64,
    pub dtheta_rad: [f64; 3],
    pub dv_mps: [f64; 3],
    pub status: u32,
}

/// Turntable encoder sample: angle of the IMU about body z.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TurntableAngle {
    pub t_ns: i64,
    pub seq: u64,
    pub angle_rad: f64,
    pub rate_radps: f64,
    pub commanded_angle_rad: f64,
    pub status: u32,
}

/// A position (+ optional velocity and attitude) fix: GNSS reference or simulated truth.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NavState {
    pub t_ns: i64,
    pub seq: u64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub height_m: f64,
    pub v_enu_mps: [f64; 3],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    /// Clockwise from north.
    pub heading_deg: f64,
    pub horizontal_std_m: f64,
    pub vertical_std_m: f64,
    pub quality: u32,
    pub status: u32,
}

/// A fixed-layout CDR message.
pub trait CdrMessage: Sized {
    fn encode(&self, out: &mut Vec<u8>);
    fn decode(b: &[u8]) -> Result<Self, DecodeError>;
}

#[inline]
fn f64_at(b: &[u8], o: usize) -> f64 {
    f64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]))
}
#[inline]
fn u64_at(b: &[u8], o: usize) -> u64 {
    u64::from_le_bytes(b[o..o + 8].try_into().unwrap_or([0; 8]))
}
#[inline]
fn u32_at(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes(b[o..o + 4].try_into().unwrap_or([0; 4]))
}

/// Checks the envelope and returns the body (after the encapsulation header).
fn body<'a>(kind: &MessageKind, b: &'a [u8]) -> Result<&'a [u8], DecodeError> {
    let want = kind.encoded_len();
    if b.len() < want {
        return Err(DecodeError::Short { schema: kind.schema_name, got: b.len(), want });
    }
    // CDR allows up to 3 bytes of trailing alignment padding; anything longer is another layout.
    if b.len() > want + 3 {
        return Err(DecodeError::Long { schema: kind.schema_name, got: b.len(), want });
    }
    let head = [b[0], b[1], b[2], b[3]];
    // The options bytes may carry padding counts; only the representation id matters.
    if head[0] != 0x00 || head[1] != 0x01 {
        return Err(DecodeError::Encapsulation(head));
    }
    Ok(&b[CDR_HEADER_LEN..want])
}

fn seq_checked(s: u64) -> Result<u64, DecodeError> {
    if s > i64::MAX as u64 {
        Err(DecodeError::Sequence(s))
    } else {
        Ok(s)
    }
}

impl CdrMessage for ImuIncrement {
    fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let d = body(&IMU_INCREMENT, b)?;
        Ok(Self {
            t_ns: u64_at(d, 0) as i64,
            seq: seq_checked(u64_at(d, 8))?,
            dtheta_rad: [f64_at(d, 16), f64_at(d, 24), f64_at(d, 32)],
            dv_mps: [f64_at(d, 40), f64_at(d, 48), f64_at(d, 56)],
            status: u32_at(d, 64),
        })
    }
    fn encode(&self, out: &mut Vec<u8>) {
        // Assembled in a fixed array and appended once: the simulator encodes 1.4 M of these
        // per hour of log, and per-field appends were most of the encoding's time.
        let mut b = [0u8; CDR_HEADER_LEN + IMU_INCREMENT.body_len];
        b[..4].copy_from_slice(&CDR_LE_HEADER);
        b[4..12].copy_from_slice(&self.t_ns.to_le_bytes());
        b[12..20].copy_from_slice(&self.seq.to_le_bytes());
        for (i, v) in self.dtheta_rad.iter().chain(&self.dv_mps).enumerate() {
            b[20 + 8 * i..28 + 8 * i].copy_from_slice(&v.to_le_bytes());
        }
        b[68..72].copy_from_slice(&self.status.to_le_bytes());
        out.extend_from_slice(&b);
    }
}

impl CdrMessage for TurntableAngle {
    fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let d = body(&TURNTABLE_ANGLE, b)?;
        Ok(Self {
            t_ns: u64_at(d, 0) as i64,
            seq: seq_checked(u64_at(d, 8))?,
            angle_rad: f64_at(d, 16),
            rate_radps: f64_at(d, 24),
            commanded_angle_rad: f64_at(d, 32),
            status: u32_at(d, 40),
        })
    }
    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&CDR_LE_HEADER);
        out.extend_from_slice(&self.t_ns.to_le_bytes());
        out.extend_from_slice(&self.seq.to_le_bytes());
        for v in [self.angle_rad, self.rate_radps, self.commanded_angle_rad] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&self.status.to_le_bytes());
    }
}

impl CdrMessage for NavState {
    fn decode(b: &[u8]) -> Result<Self, DecodeError> {
        let d = body(&NAV_STATE, b)?;
        Ok(Self {
            t_ns: u64_at(d, 0) as i64,
            seq: seq_checked(u64_at(d, 8))?,
            lat_deg: f64_at(d, 16),
            lon_deg: f64_at(d, 24),
            height_m: f64_at(d, 32),
            v_enu_mps: [f64_at(d, 40), f64_at(d, 48), f64_at(d, 56)],
            roll_deg: f64_at(d, 64),
            pitch_deg: f64_at(d, 72),
            heading_deg: f64_at(d, 80),
            horizontal_std_m: f64_at(d, 88),
            vertical_std_m: f64_at(d, 96),
            quality: u32_at(d, 104),
            status: u32_at(d, 108),
        })
    }
    fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&CDR_LE_HEADER);
        out.extend_from_slice(&self.t_ns.to_le_bytes());
        out.extend_from_slice(&self.seq.to_le_bytes());
        for v in [self.lat_deg, self.lon_deg, self.height_m].iter().chain(&self.v_enu_mps).chain(&[
            self.roll_deg,
            self.pitch_deg,
            self.heading_deg,
            self.horizontal_std_m,
            self.vertical_std_m,
        ]) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&self.quality.to_le_bytes());
        out.extend_from_slice(&self.status.to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn encoded_sizes_match_layouts() {
        let mut v = Vec::new();
        ImuIncrement::default().encode(&mut v);
        assert_eq!(v.len(), IMU_INCREMENT.encoded_len());
        v.clear();
        TurntableAngle::default().encode(&mut v);
        assert_eq!(v.len(), TURNTABLE_ANGLE.encoded_len());
        v.clear();
        NavState::default().encode(&mut v);
        assert_eq!(v.len(), NAV_STATE.encoded_len());
    }

    #[test]
    fn short_long_and_foreign_bodies_are_refused() {
        let mut v = Vec::new();
        ImuIncrement::default().encode(&mut v);
        assert!(matches!(ImuIncrement::decode(&v[..60]), Err(DecodeError::Short { got: 60, .. })));
        let mut long = v.clone();
        long.extend_from_slice(&[0; 8]);
        assert!(matches!(ImuIncrement::decode(&long), Err(DecodeError::Long { .. })));
        let mut be = v.clone();
        be[1] = 0x00; // CDR_BE
        assert!(matches!(ImuIncrement::decode(&be), Err(DecodeError::Encapsulation(_))));
    }

    #[test]
    fn definitions_declare_every_field_in_layout_order() {
        let names = |d: &str| -> Vec<String> {
            d.lines()
                .map(|l| l.split('#').next().unwrap_or("").trim())
                .filter(|l| !l.is_empty())
                .map(|l| l.split_whitespace().nth(1).unwrap_or("").to_string())
                .collect()
        };
        assert_eq!(names(IMU_INCREMENT.definition), ["t_ns", "seq", "dtheta_rad", "dv_mps", "status"]);
        assert_eq!(
            names(TURNTABLE_ANGLE.definition),
            ["t_ns", "seq", "angle_rad", "rate_radps", "commanded_angle_rad", "status"]
        );
        assert_eq!(names(NAV_STATE.definition).len(), 13);
    }

    proptest! {
        #[test]
        fn imu_round_trip(t in any::<i64>(), s in 0u64..=i64::MAX as u64, x in prop::array::uniform6(any::<f64>()), st in any::<u32>()) {
            let m = ImuIncrement { t_ns: t, seq: s, dtheta_rad: [x[0], x[1], x[2]], dv_mps: [x[3], x[4], x[5]], status: st };
            let mut v = Vec::new();
            m.encode(&mut v);
            let d = ImuIncrement::decode(&v).unwrap();
            prop_assert_eq!(d.t_ns, m.t_ns);
            prop_assert_eq!(d.seq, m.seq);
            for i in 0..3 {
                prop_assert_eq!(d.dtheta_rad[i].to_bits(), m.dtheta_rad[i].to_bits());
                prop_assert_eq!(d.dv_mps[i].to_bits(), m.dv_mps[i].to_bits());
            }
            prop_assert_eq!(d.status, m.status);
        }

        #[test]
        fn nav_round_trip(t in any::<i64>(), lat in -90.0f64..90.0, lon in -180.0f64..180.0, q in any::<u32>()) {
            let m = NavState { t_ns: t, lat_deg: lat, lon_deg: lon, quality: q, heading_deg: 12.5, ..Default::default() };
            let mut v = Vec::new();
            m.encode(&mut v);
            prop_assert_eq!(NavState::decode(&v).unwrap(), m);
        }
    }
}
