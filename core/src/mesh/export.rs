//! Mesh files for other tools: binary STL (3-D printing, most CAD), binary little-endian PLY, Wavefront OBJ, and
//! VTK XML PolyData (`.vtp`, ParaView and 3D Slicer), which also carries polylines with per-point values (the
//! skeleton with its radii).

use std::fmt::Write as _;

use nalgebra::Point3;

use super::TriangleMesh;

/// The file formats by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    Stl,
    Ply,
    Obj,
    Vtp,
}

impl MeshFormat {
    pub const ALL: [MeshFormat; 4] = [Self::Stl, Self::Ply, Self::Obj, Self::Vtp];

    pub fn extension(self) -> &'static str {
        match self {
            Self::Stl => "stl",
            Self::Ply => "ply",
            Self::Obj => "obj",
            Self::Vtp => "vtp",
        }
    }

    pub fn encode(self, mesh: &TriangleMesh) -> Vec<u8> {
        match self {
            Self::Stl => stl(mesh),
            Self::Ply => ply(mesh),
            Self::Obj => obj(mesh).into_bytes(),
            Self::Vtp => vtp(mesh).into_bytes(),
        }
    }
}

pub fn stl(mesh: &TriangleMesh) -> Vec<u8> {
    let mut out = Vec::with_capacity(84 + 50 * mesh.triangles.len());
    let mut header = b"carina airway lumen, LPS mm".to_vec();
    header.resize(80, b' ');
    out.extend_from_slice(&header);
    out.extend_from_slice(&(mesh.triangles.len() as u32).to_le_bytes());
    for t in 0..mesh.triangles.len() {
        let n = mesh
            .triangle_normal(t)
            .try_normalize(1e-20)
            .unwrap_or_default();
        for x in n
            .iter()
            .chain(mesh.triangle(t).iter().flat_map(|p| p.coords.iter()))
        {
            out.extend_from_slice(&(*x as f32).to_le_bytes());
        }
        out.extend_from_slice(&0u16.to_le_bytes());
    }
    out
}

pub fn ply(mesh: &TriangleMesh) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment carina airway lumen, LPS mm\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nelement face {}\n\
         property list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    let mut out = header.into_bytes();
    for p in &mesh.vertices {
        for x in p.coords.iter() {
            out.extend_from_slice(&(*x as f32).to_le_bytes());
        }
    }
    for tri in &mesh.triangles {
        out.push(3);
        for &i in tri {
            out.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    out
}

pub fn obj(mesh: &TriangleMesh) -> String {
    let mut out = String::from("# carina airway lumen, LPS mm\n");
    for p in &mesh.vertices {
        let _ = writeln!(out, "v {:.5} {:.5} {:.5}", p.x, p.y, p.z);
    }
    for tri in &mesh.triangles {
        let _ = writeln!(out, "f {} {} {}", tri[0] + 1, tri[1] + 1, tri[2] + 1);
    }
    out
}

fn points_xml(out: &mut String, points: impl Iterator<Item = Point3<f64>>) {
    out.push_str(
        "<Points><DataArray type=\"Float32\" NumberOfComponents=\"3\" format=\"ascii\">\n",
    );
    for p in points {
        let _ = writeln!(out, "{:.5} {:.5} {:.5}", p.x, p.y, p.z);
    }
    out.push_str("</DataArray></Points>\n");
}

fn cells_xml(out: &mut String, cells: &[Vec<u32>]) {
    out.push_str("<DataArray type=\"Int32\" Name=\"connectivity\" format=\"ascii\">\n");
    for c in cells {
        let line: Vec<String> = c.iter().map(u32::to_string).collect();
        out.push_str(&line.join(" "));
        out.push('\n');
    }
    out.push_str("</DataArray>\n<DataArray type=\"Int32\" Name=\"offsets\" format=\"ascii\">\n");
    let mut end = 0;
    for c in cells {
        end += c.len();
        let _ = write!(out, "{end} ");
    }
    out.push_str("\n</DataArray>\n");
}

pub fn vtp(mesh: &TriangleMesh) -> String {
    let mut out = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\">\n<PolyData>\n",
    );
    let _ = writeln!(
        out,
        "<Piece NumberOfPoints=\"{}\" NumberOfPolys=\"{}\">",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    points_xml(&mut out, mesh.vertices.iter().copied());
    out.push_str("<Polys>\n");
    let cells: Vec<Vec<u32>> = mesh.triangles.iter().map(|t| t.to_vec()).collect();
    cells_xml(&mut out, &cells);
    out.push_str("</Polys>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    out
}

/// Polylines with one value per point (e.g. the skeleton's branches and their radii, mm) and one per line
/// (e.g. the branch's generation).
pub fn vtp_polylines(
    lines: &[Vec<Point3<f64>>],
    point_values: (&str, &[Vec<f64>]),
    line_values: (&str, &[i64]),
) -> String {
    let count: usize = lines.iter().map(Vec::len).sum();
    let mut out = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\">\n<PolyData>\n",
    );
    let _ = writeln!(
        out,
        "<Piece NumberOfPoints=\"{count}\" NumberOfLines=\"{}\">",
        lines.len()
    );
    let _ = writeln!(
        out,
        "<PointData Scalars=\"{0}\"><DataArray type=\"Float32\" Name=\"{0}\" format=\"ascii\">",
        point_values.0
    );
    for v in point_values.1.iter().flatten() {
        let _ = write!(out, "{v:.4} ");
    }
    out.push_str("\n</DataArray></PointData>\n");
    let _ = writeln!(
        out,
        "<CellData Scalars=\"{0}\"><DataArray type=\"Int32\" Name=\"{0}\" format=\"ascii\">",
        line_values.0
    );
    for v in line_values.1 {
        let _ = write!(out, "{v} ");
    }
    out.push_str("\n</DataArray></CellData>\n");
    points_xml(&mut out, lines.iter().flatten().copied());
    out.push_str("<Lines>\n");
    let mut next = 0u32;
    let cells: Vec<Vec<u32>> = lines
        .iter()
        .map(|l| {
            let c: Vec<u32> = (next..next + l.len() as u32).collect();
            next += l.len() as u32;
            c
        })
        .collect();
    cells_xml(&mut out, &cells);
    out.push_str("</Lines>\n</Piece>\n</PolyData>\n</VTKFile>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron() -> TriangleMesh {
        TriangleMesh {
            vertices: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
                Point3::new(0.0, 0.0, 1.0),
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        }
    }

    #[test]
    fn files_have_the_sizes_and_counts_their_formats_define() {
        let m = tetrahedron();
        assert!(m.topology().watertight);
        assert!(m.signed_volume() > 0.0);
        let s = stl(&m);
        assert_eq!(s.len(), 84 + 50 * 4);
        assert_eq!(u32::from_le_bytes(s[80..84].try_into().unwrap()), 4);
        let p = ply(&m);
        let end = p.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        assert_eq!(p.len() - end, 4 * 12 + 4 * 13);
        let o = obj(&m);
        assert_eq!(o.lines().filter(|l| l.starts_with("v ")).count(), 4);
        assert!(o.contains("f 2 3 4"));
        let v = vtp(&m);
        assert!(v.contains("NumberOfPoints=\"4\" NumberOfPolys=\"4\""));
        assert!(v.contains("3 6 9 12"));
    }
}
