//! `deformation.bin`: the reference mesh and its per-vertex displacement fields, which turn shape coefficients b
//! into a mesh: vertex + offset + Σ_k b_k mode_k (Eq. 4 evaluated at the vertices).
//!
//! The layout, little endian, with no header (V, T and K are in `shape_model.json`'s `deformation`):
//!
//! | part     | type  | count     | what                                                            |
//! |----------|-------|-----------|-----------------------------------------------------------------|
//! | vertices | `f32` | V × 3     | the reference mesh's vertices, CT LPS mm                        |
//! | offset   | `f32` | V × 3     | the mean shape's displacement from the reference phase, mm      |
//! | modes    | `f32` | K × V × 3 | each mode's displacement per unit of b_k, mm                    |
//! | triangles| `u32` | T × 3     | vertex indices, counter-clockwise seen from outside the airway  |
//!
//! The file is exactly 4 × (3V(2 + K) + 3T) bytes; the browser's 3-D view reads the same layout.

use nalgebra::Point3;

use super::DeformationLayout;
use crate::airway_model::motion_model::DeformationBasis;
use crate::error::FormatError;
use crate::mesh::TriangleMesh;

/// The layout in one line, as `shape_model.json` states it.
pub const LAYOUT: &str =
    "little endian: f32 vertices[V][3], f32 offset[V][3], f32 modes[K][V][3], u32 triangles[T][3]";

#[derive(Debug, Clone, PartialEq)]
pub struct DeformationFile {
    pub vertices: Vec<[f32; 3]>,
    pub offset: Vec<[f32; 3]>,
    pub modes: Vec<Vec<[f32; 3]>>,
    pub triangles: Vec<[u32; 3]>,
}

impl DeformationFile {
    pub fn of(mesh: &TriangleMesh, basis: &DeformationBasis) -> Self {
        let f32s = |v: &nalgebra::Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        Self {
            vertices: mesh.vertices.iter().map(|p| f32s(&p.coords)).collect(),
            offset: basis.offset.iter().map(f32s).collect(),
            modes: basis
                .modes
                .iter()
                .map(|field| field.iter().map(f32s).collect())
                .collect(),
            triangles: mesh.triangles.clone(),
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        let v = self.vertices.len();
        let mut bytes =
            Vec::with_capacity(4 * (3 * v * (2 + self.modes.len()) + 3 * self.triangles.len()));
        let fields = std::iter::once(&self.vertices)
            .chain(std::iter::once(&self.offset))
            .chain(&self.modes);
        for field in fields {
            for x in field.iter().flatten() {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
        }
        for i in self.triangles.iter().flatten() {
            bytes.extend_from_slice(&i.to_le_bytes());
        }
        bytes
    }

    /// Reads `file` with the counts of its shape model; refuses a file of another length, or a triangle that
    /// names a vertex the file does not have.
    pub fn decode(
        file: &str,
        bytes: &[u8],
        layout: &DeformationLayout,
    ) -> Result<Self, FormatError> {
        let (v, t, k) = (layout.vertices, layout.triangles, layout.modes);
        let expected = v
            .checked_mul(3 * (2 + k))
            .and_then(|floats| floats.checked_add(t.checked_mul(3)?))
            .and_then(|words| words.checked_mul(4));
        if expected != Some(bytes.len()) {
            return Err(FormatError::new(
                file,
                format!(
                    "holds {} bytes; its shape model ({v} vertices, {t} triangles, {k} modes) makes it {} bytes",
                    bytes.len(),
                    expected.map_or("more than addressable".to_string(), |e| e.to_string())
                ),
            ));
        }
        let mut words = bytes.chunks_exact(4).map(|w| [w[0], w[1], w[2], w[3]]);
        let mut field = |n: usize| -> Vec<[f32; 3]> {
            (0..n)
                .map(|_| {
                    let mut xyz = [0f32; 3];
                    for x in &mut xyz {
                        *x = words.next().map_or(f32::NAN, f32::from_le_bytes);
                    }
                    xyz
                })
                .collect()
        };
        let vertices = field(v);
        let offset = field(v);
        let modes = (0..k).map(|_| field(v)).collect();
        let triangles: Vec<[u32; 3]> = (0..t)
            .map(|_| {
                let mut tri = [0u32; 3];
                for i in &mut tri {
                    *i = words.next().map_or(u32::MAX, u32::from_le_bytes);
                }
                tri
            })
            .collect();
        if let Some((n, tri)) = triangles
            .iter()
            .enumerate()
            .find(|(_, tri)| tri.iter().any(|&i| i as usize >= v))
        {
            return Err(FormatError::new(
                file,
                format!("triangle {n} names vertex {tri:?}, past the {v} vertices"),
            ));
        }
        Ok(Self {
            vertices,
            offset,
            modes,
            triangles,
        })
    }

    /// The reference mesh deformed to shape coefficients `b` (missing ones are 0).
    pub fn deform(&self, b: &[f64]) -> TriangleMesh {
        let mut vertices = vec![Point3::origin(); self.vertices.len()];
        self.deform_vertices(b, &mut vertices);
        TriangleMesh {
            vertices,
            triangles: self.triangles.clone(),
        }
    }

    /// The vertices alone of [`Self::deform`], written over `out` (one per vertex): a tracker deforms the airway
    /// for every field, and neither the triangles nor a new buffer change from one to the next.
    pub fn deform_vertices(&self, b: &[f64], out: &mut [Point3<f64>]) {
        for (i, p) in out.iter_mut().enumerate().take(self.vertices.len()) {
            let mut at = Point3::from(self.vertices[i].map(f64::from))
                + nalgebra::Vector3::from(self.offset[i].map(f64::from));
            for (field, &bk) in self.modes.iter().zip(b) {
                at += nalgebra::Vector3::from(field[i].map(f64::from)) * bk;
            }
            *p = at;
        }
    }
}
