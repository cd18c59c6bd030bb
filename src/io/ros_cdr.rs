//! The ROS 2 messages tether imports, decoded from their CDR serialisation (OMG XCDR1, as
//! rmw writes it into bags): a 4-byte encapsulation header (`00 01`: little-endian, `00 00`:
//! big-endian), then the fields in order, each primitive aligned to its size from the end of
//! the header; strings as a `u32` length (with the terminating NUL) and the bytes.
//!
//! `sensor_msgs/msg/Imu`, `sensor_msgs/msg/NavSatFix` and `nav_msgs/msg/Odometry`, reading
//! the fields tether uses and skipping the rest in place.

/// Why a message could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    /// The message ends before a field.
    #[error("the message ends at byte {len} inside `{field}` (at byte {offset})")]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// Its offset in the message.
        offset: usize,
        /// The message's length.
        len: usize,
    },
    /// An encapsulation other than plain CDR.
    #[error("unsupported CDR encapsulation {0:#06x} (expected 0x0000 or 0x0001, plain CDR)")]
    Encapsulation(u16),
    /// A string that is not UTF-8 or lacks its NUL.
    #[error("`{0}` is not a NUL-terminated UTF-8 string")]
    BadString(&'static str),
}

/// A cursor over one CDR message.
struct Cdr<'a> {
    data: &'a [u8],
    /// From the end of the encapsulation header.
    pos: usize,
    little: bool,
}

impl<'a> Cdr<'a> {
    fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        if data.len() < 4 {
            return Err(CdrError::Truncated {
                field: "encapsulation header",
                offset: 0,
                len: data.len(),
            });
        }
        let kind = u16::from_be_bytes([data[0], data[1]]);
        let little = match kind {
            0x0001 => true,
            0x0000 => false,
            other => return Err(CdrError::Encapsulation(other)),
        };
        Ok(Self {
            data: &data[4..],
            pos: 0,
            little,
        })
    }

    /// The next `N` bytes after aligning to `N` (primitives of size `N`).
    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        self.pos = self.pos.div_ceil(N) * N;
        let bytes = self
            .data
            .get(self.pos..self.pos + N)
            .ok_or(CdrError::Truncated {
                field,
                offset: self.pos + 4,
                len: self.data.len() + 4,
            })?;
        self.pos += N;
        let mut out: [u8; N] = bytes.try_into().expect("N bytes");
        if !self.little {
            out.reverse();
        }
        Ok(out)
    }

    fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.take::<8>(field)?))
    }

    fn f64s<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }

    fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.take::<4>(field)?))
    }

    fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.take::<4>(field)?))
    }

    fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let len = self.u32(field)? as usize;
        let bytes = self
            .data
            .get(self.pos..self.pos + len)
            .ok_or(CdrError::Truncated {
                field,
                offset: self.pos + 4,
                len: self.data.len() + 4,
            })?;
        self.pos += len;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map(str::to_owned)
                .map_err(|_| CdrError::BadString(field)),
            None => Ok(String::new()),
            _ => Err(CdrError::BadString(field)),
        }
    }

    /// `std_msgs/Header`: the stamp in seconds (the frame id is read and dropped).
    fn header(&mut self) -> Result<f64, CdrError> {
        let sec = self.i32("header.stamp.sec")?;
        let nanosec = self.u32("header.stamp.nanosec")?;
        self.string("header.frame_id")?;
        Ok(f64::from(sec) + f64::from(nanosec) * 1e-9)
    }
}

/// `sensor_msgs/msg/Imu`'s stamp, rate and specific force (its orientation is not used).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuMessage {
    /// `header.stamp` (s).
    pub t: f64,
    /// `angular_velocity` (rad/s).
    pub gyro: [f64; 3],
    /// `linear_acceleration` (m/s²).
    pub accel: [f64; 3],
}

/// Decodes a `sensor_msgs/msg/Imu`.
pub fn decode_imu(data: &[u8]) -> Result<ImuMessage, CdrError> {
    let mut c = Cdr::new(data)?;
    let t = c.header()?;
    c.f64s::<4>("orientation")?;
    c.f64s::<9>("orientation_covariance")?;
    let gyro = c.f64s::<3>("angular_velocity")?;
    c.f64s::<9>("angular_velocity_covariance")?;
    let accel = c.f64s::<3>("linear_acceleration")?;
    c.f64s::<9>("linear_acceleration_covariance")?;
    Ok(ImuMessage { t, gyro, accel })
}

/// `sensor_msgs/msg/NavSatFix`'s stamp, fix status, position and covariance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NavSatFixMessage {
    /// `header.stamp` (s).
    pub t: f64,
    /// `status.status`: −1 no fix, 0 fix, 1 SBAS, 2 GBAS.
    pub status: i8,
    /// Degrees.
    pub latitude: f64,
    /// Degrees.
    pub longitude: f64,
    /// Metres above the WGS-84 ellipsoid.
    pub altitude: f64,
    /// ENU, row-major (m²).
    pub position_covariance: [f64; 9],
    /// 0 unknown, 1 approximated, 2 diagonal known, 3 known.
    pub covariance_type: u8,
}

/// Decodes a `sensor_msgs/msg/NavSatFix`.
pub fn decode_nav_sat_fix(data: &[u8]) -> Result<NavSatFixMessage, CdrError> {
    let mut c = Cdr::new(data)?;
    let t = c.header()?;
    let status = c.take::<1>("status.status")?[0] as i8;
    c.take::<2>("status.service")?;
    let latitude = c.f64("latitude")?;
    let longitude = c.f64("longitude")?;
    let altitude = c.f64("altitude")?;
    let position_covariance = c.f64s::<9>("position_covariance")?;
    let covariance_type = c.take::<1>("position_covariance_type")?[0];
    Ok(NavSatFixMessage {
        t,
        status,
        latitude,
        longitude,
        altitude,
        position_covariance,
        covariance_type,
    })
}

/// `nav_msgs/msg/Odometry`'s stamp and pose (position, quaternion `[x, y, z, w]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryMessage {
    /// `header.stamp` (s).
    pub t: f64,
    /// `pose.pose.position`.
    pub position: [f64; 3],
    /// `pose.pose.orientation` as `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

/// Decodes a `nav_msgs/msg/Odometry`.
pub fn decode_odometry(data: &[u8]) -> Result<OdometryMessage, CdrError> {
    let mut c = Cdr::new(data)?;
    let t = c.header()?;
    c.string("child_frame_id")?;
    let position = c.f64s::<3>("pose.pose.position")?;
    let orientation = c.f64s::<4>("pose.pose.orientation")?;
    c.f64s::<36>("pose.covariance")?;
    c.f64s::<6>("twist.twist")?;
    c.f64s::<36>("twist.covariance")?;
    Ok(OdometryMessage {
        t,
        position,
        orientation,
    })
}

/// CDR encoding of the same messages, for tests (what rmw writes, little-endian).
#[cfg(test)]
pub(crate) mod encode {
    /// Little-endian CDR writer.
    #[derive(Default)]
    pub struct Writer(pub Vec<u8>);

    impl Writer {
        pub fn new() -> Self {
            Self(vec![0, 1, 0, 0])
        }
        fn align(&mut self, n: usize) {
            while !(self.0.len() - 4).is_multiple_of(n) {
                self.0.push(0);
            }
        }
        pub fn f64(&mut self, v: f64) -> &mut Self {
            self.align(8);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
            v.iter().for_each(|&x| {
                self.f64(x);
            });
            self
        }
        pub fn u32(&mut self, v: u32) -> &mut Self {
            self.align(4);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        pub fn u8(&mut self, v: u8) -> &mut Self {
            self.0.push(v);
            self
        }
        pub fn u16(&mut self, v: u16) -> &mut Self {
            self.align(2);
            self.0.extend_from_slice(&v.to_le_bytes());
            self
        }
        pub fn string(&mut self, s: &str) -> &mut Self {
            self.u32(s.len() as u32 + 1);
            self.0.extend_from_slice(s.as_bytes());
            self.0.push(0);
            self
        }
        pub fn header(&mut self, sec: u32, nanosec: u32, frame: &str) -> &mut Self {
            self.u32(sec).u32(nanosec).string(frame)
        }
    }

    pub fn imu(sec: u32, nanosec: u32, gyro: [f64; 3], accel: [f64; 3]) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(sec, nanosec, "imu_link")
            .f64s(&[0.0, 0.0, 0.0, 1.0])
            .f64s(&[0.0; 9])
            .f64s(&gyro)
            .f64s(&[0.0; 9])
            .f64s(&accel)
            .f64s(&[0.0; 9]);
        w.0
    }

    pub fn fix(sec: u32, lat: f64, lon: f64, alt: f64, variance: f64) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(sec, 0, "gps")
            .u8(0)
            .u16(1)
            .f64(lat)
            .f64(lon)
            .f64(alt);
        w.f64s(&[variance, 0.0, 0.0, 0.0, variance, 0.0, 0.0, 0.0, variance])
            .u8(2);
        w.0
    }

    pub fn odometry(sec: u32, nanosec: u32, position: [f64; 3], q: [f64; 4]) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(sec, nanosec, "odom")
            .string("base_footprint")
            .f64s(&position)
            .f64s(&q)
            .f64s(&[0.0; 36])
            .f64s(&[0.0; 6])
            .f64s(&[0.0; 36]);
        w.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_decode_what_was_encoded_and_truncation_is_an_error() {
        let imu = encode::imu(12, 500_000_000, [0.1, -0.2, 0.3], [0.5, 0.0, 9.8]);
        assert_eq!(
            decode_imu(&imu).unwrap(),
            ImuMessage {
                t: 12.5,
                gyro: [0.1, -0.2, 0.3],
                accel: [0.5, 0.0, 9.8]
            }
        );
        let odom = encode::odometry(3, 0, [1.0, 2.0, 0.0], [0.0, 0.0, 0.6, 0.8]);
        let o = decode_odometry(&odom).unwrap();
        assert_eq!(
            (o.t, o.position, o.orientation),
            (3.0, [1.0, 2.0, 0.0], [0.0, 0.0, 0.6, 0.8])
        );
        let fix = decode_nav_sat_fix(&encode::fix(7, 49.0, 8.4, 110.0, 4.0)).unwrap();
        assert_eq!(
            (
                fix.status,
                fix.latitude,
                fix.covariance_type,
                fix.position_covariance[4]
            ),
            (0, 49.0, 2, 4.0)
        );
        let e = decode_imu(&imu[..100]).unwrap_err();
        assert!(matches!(e, CdrError::Truncated { .. }), "{e}");
        assert_eq!(
            decode_imu(&[0, 9, 0, 0]).unwrap_err(),
            CdrError::Encapsulation(9)
        );
    }
}
