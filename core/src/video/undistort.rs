use image::{Rgb, RgbImage};
use nalgebra::Vector2;

use crate::camera::CameraCalibration;

/// Removes lens distortion: each output pixel, as seen by an ideal pinhole with the same intrinsics, is looked
/// up where the real lens put it, with bilinear interpolation. Pixels the lens never saw are black.
pub fn undistort(image: &RgbImage, calibration: &CameraCalibration) -> RgbImage {
    let (w, h) = image.dimensions();
    // A calibration made at another size still applies, scaled: intrinsics scale with the image.
    let sx = f64::from(w) / f64::from(calibration.image_size[0].max(1));
    let sy = f64::from(h) / f64::from(calibration.image_size[1].max(1));
    let (fx, fy, cx, cy) = (
        calibration.fx * sx,
        calibration.fy * sy,
        calibration.cx * sx,
        calibration.cy * sy,
    );
    RgbImage::from_fn(w, h, |u, v| {
        let ideal = Vector2::new((f64::from(u) - cx) / fx, (f64::from(v) - cy) / fy);
        let d = calibration.lens.distort(ideal);
        let (x, y) = (fx * d.x + calibration.skew * sx * d.y + cx, fy * d.y + cy);
        bilinear(image, x, y)
    })
}

fn bilinear(image: &RgbImage, x: f64, y: f64) -> Rgb<u8> {
    let (w, h) = image.dimensions();
    if !(x >= 0.0 && y >= 0.0 && x <= f64::from(w - 1) && y <= f64::from(h - 1)) {
        return Rgb([0, 0, 0]);
    }
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - f64::from(x0), y - f64::from(y0));
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let at = |x, y| f64::from(image.get_pixel(x, y)[c]);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        *o = (top * (1.0 - fy) + bottom * fy).round().clamp(0.0, 255.0) as u8;
    }
    Rgb(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::LensModel;

    #[test]
    fn a_distorted_grid_point_returns_to_where_a_pinhole_sees_it() {
        let calibration = CameraCalibration {
            image_size: [200, 160],
            fx: 120.0,
            fy: 120.0,
            cx: 100.0,
            cy: 80.0,
            skew: 0.0,
            lens: LensModel::RadialTangential {
                k: [-0.25, 0.05, 0.0, 0.0, 0.0, 0.0],
                p: [0.0, 0.0],
            },
            sensor_to_camera: None,
        };
        // Draw one bright dot where the lens images the ray through ideal pixel (160, 120).
        let ideal = Vector2::new((160.0 - 100.0) / 120.0, (120.0 - 80.0) / 120.0);
        let d = calibration.lens.distort(ideal);
        let (x, y) = (
            (120.0 * d.x + 100.0).round() as u32,
            (120.0 * d.y + 80.0).round() as u32,
        );
        let mut img = RgbImage::new(200, 160);
        for dy in 0..3 {
            for dx in 0..3 {
                img.put_pixel(x + dx - 1, y + dy - 1, Rgb([255, 255, 255]));
            }
        }
        let out = undistort(&img, &calibration);
        assert!(
            out.get_pixel(160, 120)[0] > 128,
            "the dot is back at the ideal pixel"
        );
        assert_eq!(
            out.get_pixel(x, y)[0],
            0,
            "and no longer where the lens put it"
        );
    }
}
