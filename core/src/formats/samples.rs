//! Raw voxel samples as the formats store them, turned into [`Voxels`].

use crate::volume::Voxels;

/// The scalar types image formats store.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElementType {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
}

impl ElementType {
    pub fn size(self) -> usize {
        match self {
            Self::U8 | Self::I8 => 1,
            Self::U16 | Self::I16 => 2,
            Self::U32 | Self::I32 | Self::F32 => 4,
            Self::U64 | Self::I64 | Self::F64 => 8,
        }
    }

    fn read(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:literal) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                (if big_endian {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }) as f64
            }};
        }
        match self {
            Self::U8 => f64::from(b[0]),
            Self::I8 => f64::from(b[0] as i8),
            Self::U16 => num!(u16, 2),
            Self::I16 => num!(i16, 2),
            Self::U32 => num!(u32, 4),
            Self::I32 => num!(i32, 4),
            Self::U64 => num!(u64, 8),
            Self::I64 => num!(i64, 8),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }
}

/// Linear rescaling `value = slope · stored + intercept`, as NIfTI, DICOM and friends define it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rescale {
    pub slope: f64,
    pub intercept: f64,
}

impl Rescale {
    pub const IDENTITY: Rescale = Rescale {
        slope: 1.0,
        intercept: 0.0,
    };
}

/// Decodes `count` samples. The result is `i16` when every rescaled value is an integer in i16's range (CT in
/// HU nearly always is), `f32` otherwise. Two passes, so that no wider intermediate copy is made, each in parallel;
/// 8- and 16-bit signed samples and bytes without rescaling are read straight into i16 (a chest mask's 90 MB in a
/// few tens of milliseconds).
pub fn decode(
    raw: &[u8],
    ty: ElementType,
    big_endian: bool,
    count: usize,
    rescale: Rescale,
) -> Voxels {
    use rayon::prelude::*;
    if rescale == Rescale::IDENTITY {
        match ty {
            ElementType::I16 => {
                return Voxels::I16(
                    raw[..2 * count]
                        .par_chunks_exact(2)
                        .map(|b| {
                            let pair = [b[0], b[1]];
                            if big_endian {
                                i16::from_be_bytes(pair)
                            } else {
                                i16::from_le_bytes(pair)
                            }
                        })
                        .collect(),
                )
            }
            ElementType::U8 => {
                return Voxels::I16(raw[..count].par_iter().map(|&b| i16::from(b)).collect())
            }
            ElementType::I8 => {
                return Voxels::I16(
                    raw[..count]
                        .par_iter()
                        .map(|&b| i16::from(b as i8))
                        .collect(),
                )
            }
            _ => {}
        }
    }
    let size = ty.size();
    let value =
        |n: usize| rescale.slope * ty.read(&raw[n * size..], big_endian) + rescale.intercept;
    let fits_i16 = (0..count).into_par_iter().all(|n| {
        let v = value(n);
        v.fract() == 0.0 && (f64::from(i16::MIN)..=f64::from(i16::MAX)).contains(&v)
    });
    if fits_i16 {
        Voxels::I16(
            (0..count)
                .into_par_iter()
                .map(|n| value(n) as i16)
                .collect(),
        )
    } else {
        Voxels::F32(
            (0..count)
                .into_par_iter()
                .map(|n| value(n) as f32)
                .collect(),
        )
    }
}

/// Little-endian bytes of the voxels, in their own type.
pub fn encode_le(voxels: &Voxels) -> Vec<u8> {
    match voxels {
        Voxels::I16(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        Voxels::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rescaled_integers_stay_i16_and_fractions_become_f32() {
        let raw: Vec<u8> = [0u16, 1024, 3071]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        let ct = Rescale {
            slope: 1.0,
            intercept: -1024.0,
        };
        assert_eq!(
            decode(&raw, ElementType::U16, true, 3, ct),
            Voxels::I16(vec![-1024, 0, 2047])
        );
        let half = Rescale {
            slope: 0.5,
            intercept: 0.0,
        };
        assert_eq!(
            decode(&raw, ElementType::U16, true, 3, half),
            Voxels::F32(vec![0.0, 512.0, 1535.5])
        );
        let wide: Vec<u8> = [40000i32, -5]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        assert_eq!(
            decode(&wide, ElementType::I32, false, 2, Rescale::IDENTITY),
            Voxels::F32(vec![40000.0, -5.0])
        );
    }

    #[test]
    fn the_direct_paths_read_what_the_general_one_reads() {
        // The general path, by hand: each sample read as f64, rescaled (identity) and cut to i16.
        let general = |raw: &[u8], ty: ElementType, big: bool, count: usize| -> Vec<i16> {
            (0..count)
                .map(|n| ty.read(&raw[n * ty.size()..], big) as i16)
                .collect()
        };
        let bytes: Vec<u8> = (0..4001u32)
            .map(|n| (n.wrapping_mul(2654435761) >> 13) as u8)
            .collect();
        for (ty, count) in [
            (ElementType::I16, 2000),
            (ElementType::U8, 4001),
            (ElementType::I8, 4001),
        ] {
            for big in [false, true] {
                let Voxels::I16(got) = decode(&bytes, ty, big, count, Rescale::IDENTITY) else {
                    panic!("{ty:?} stays i16")
                };
                assert_eq!(
                    got,
                    general(&bytes, ty, big, count),
                    "{ty:?} big-endian {big}"
                );
            }
        }
    }
}
