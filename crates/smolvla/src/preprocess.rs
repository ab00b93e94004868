//! LeRobot's input side: images resized with padding (`resize_with_pad`, then x·2−1, per-camera
//! masks, absent cameras as −1 images), the instruction tokenized (`tokenize.rs`), state and
//! action normalised with the statistics its processors saved (`checkpoint.rs` reads them).

use tch::{Kind, Tensor};

use crate::config::SmolVlaConfig;
use crate::error::{invalid, Result};

/// LeRobot's `resize_with_pad` (smolvla/xvla convention): keep the aspect ratio, bilinear with
/// align_corners = false, pad on the left and the top with `pad_value`. `[B, C, H, W]` f32.
pub fn resize_with_pad(img: &Tensor, height: i64, width: i64, pad_value: f64) -> Result<Tensor> {
    let s = img.size();
    if s.len() != 4 {
        return Err(invalid(
            "resize_with_pad",
            format!("(b,c,h,w) expected, got {s:?}"),
        ));
    }
    let (h, w) = (s[2], s[3]);
    if h == height && w == width {
        return Ok(img.shallow_clone());
    }
    // Python: ratio = max(w / width, h / height); int(h / ratio) truncates.
    let ratio = (w as f64 / width as f64).max(h as f64 / height as f64);
    let rh = (h as f64 / ratio) as i64;
    let rw = (w as f64 / ratio) as i64;
    let resized = img.upsample_bilinear2d([rh, rw], false, None, None);
    let (ph, pw) = ((height - rh).max(0), (width - rw).max(0));
    Ok(resized.pad([pw, 0, ph, 0], "constant", Some(pad_value)))
}

/// LeRobot's `prepare_images` for the cameras the policy was configured with, in its order:
/// `present[i]` is camera i's `[B, 3, H, W]` image in [0, 1] and optional `[B]` padding mask, or
/// None when the camera is missing (LeRobot then adds up to `empty_cameras` −1 images with a
/// false mask, and needs at least one present camera).
pub fn prepare_images(
    cfg: &SmolVlaConfig,
    present: &[Option<(Tensor, Option<Tensor>)>],
) -> Result<(Vec<Tensor>, Vec<Tensor>)> {
    let (h, w) = cfg.image_hw();
    let (mut images, mut masks) = (Vec::new(), Vec::new());
    for (img, mask) in present.iter().flatten() {
        let img = resize_with_pad(&img.to_kind(Kind::Float), h as i64, w as i64, 0.0)?;
        let (b, dev) = (img.size()[0], img.device());
        images.push(img * 2.0 - 1.0);
        masks.push(match mask {
            Some(m) => m.to_kind(Kind::Bool),
            None => Tensor::ones([b], (Kind::Bool, dev)),
        });
    }
    let Some(first) = images.first().map(|t| t.shallow_clone()) else {
        return Err(invalid(
            "prepare_images",
            "all image features are missing; at least one expected",
        ));
    };
    let missing = present.iter().filter(|p| p.is_none()).count();
    for _ in 0..missing.min(cfg.empty_cameras) {
        images.push(first.ones_like() * -1.0);
        masks.push(masks[0].zeros_like());
    }
    Ok((images, masks))
}

/// Zero-pads the last dimension to `dim` (LeRobot's `pad_vector`; longer vectors are kept).
pub fn pad_vector(x: &Tensor, dim: usize) -> Tensor {
    let n = *x.size().last().expect("at least one dimension");
    if n >= dim as i64 {
        return x.shallow_clone();
    }
    x.constant_pad_nd([0, dim as i64 - n])
}
