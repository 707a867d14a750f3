//! The 3D scene of one robot at one step, built from MuJoCo's geom poses, with the marks a
//! reader needs to see where it is: a floor grid, and the task's target (ant-goal: the goal
//! and the disk goals are drawn from; halfcheetah-speed: a post that moves at the target
//! speed). The cheetah's scene is drawn in a frame that follows its torso along x, with the
//! floor marks sliding past, so that a fixed camera keeps it whole and its speed shows.

use crate::{Recording, Result};
use envs::EnvKind;
use mujoco_sys::{Data, GeomType};

/// Floor marks every metre; the cheetah's within this many metres of its torso.
const CHEETAH_MARKS_AHEAD: i64 = 8;
/// ant-goal's floor is drawn out to this radius (its goals lie within 10 m).
const ANT_FLOOR_HALF: f32 = 11.0;
/// The target's colour (gold: no learner's).
const TARGET_GOLD: [u8; 3] = [255, 200, 0];
const MARK_GREY: [u8; 3] = [120, 120, 120];

/// The shift that takes world coordinates to the scene's frame: the cheetah's torso x, so
/// that it stays at the origin; none for the ant, which is seen in the world frame.
pub(crate) fn frame_shift(kind: EnvKind, data: &Data) -> f32 {
    match kind {
        EnvKind::HalfCheetahSpeed => data.qpos()[0] as f32,
        _ => 0.0,
    }
}

fn lines(strips: Vec<Vec<[f32; 3]>>, color: [u8; 3], radius: f32) -> rerun::LineStrips3D {
    rerun::LineStrips3D::new(strips)
        .with_colors([rerun::Color::from_rgb(color[0], color[1], color[2])])
        .with_radii([rerun::Radius::new_scene_units(radius)])
}

impl Recording {
    /// What does not move in an episode's scene: ant-goal's floor grid, the disk of goals
    /// and the goal; logged once, without time.
    pub(crate) fn static_scene(&self, base: &str, kind: EnvKind, theta: &[f64]) -> Result<()> {
        if kind != EnvKind::AntGoal || theta.len() < 2 {
            return Ok(());
        }
        let h = ANT_FLOOR_HALF;
        let mut grid = Vec::new();
        for k in -(h as i32)..=(h as i32) {
            let k = k as f32;
            grid.push(vec![[k, -h, 0.0], [k, h, 0.0]]);
            grid.push(vec![[-h, k, 0.0], [h, k, 0.0]]);
        }
        let circle: Vec<[f32; 3]> = (0..=96)
            .map(|i| {
                let a = i as f32 / 96.0 * std::f32::consts::TAU;
                [10.0 * a.cos(), 10.0 * a.sin(), 0.0]
            })
            .collect();
        let (gx, gy) = (theta[0] as f32, theta[1] as f32);
        let log = |entity: &str, value: &dyn rerun::AsComponents| {
            self.stream
                .log_static(format!("{base}/{entity}"), value)
                .map_err(|e| self.err(e))
        };
        log("marks", &lines(grid, MARK_GREY, 0.01))?;
        log("goal_disk", &lines(vec![circle], MARK_GREY, 0.03))?;
        log(
            "goal",
            &rerun::Ellipsoids3D::from_centers_and_radii([(gx, gy, 0.4)], [0.4])
                .with_colors([rerun::Color::from_rgb(TARGET_GOLD[0], TARGET_GOLD[1], TARGET_GOLD[2])])
                .with_fill_mode(rerun::FillMode::Solid),
        )?;
        log(
            "goal_post",
            &lines(vec![vec![[gx, gy, 0.0], [gx, gy, 2.0]]], TARGET_GOLD, 0.05),
        )
    }

    /// The marks that move with the cheetah's frame at step `t`: the floor lines near the
    /// torso, and the post where a runner at exactly the target speed `target` would be.
    fn moving_marks(&self, base: &str, shift: f32, t: usize, dt: f64, target: f64) -> Result<()> {
        let near = shift.round() as i64;
        let marks: Vec<Vec<[f32; 3]>> = (near - CHEETAH_MARKS_AHEAD..=near + CHEETAH_MARKS_AHEAD)
            .map(|m| {
                let x = m as f32 - shift;
                // Every fifth metre is marked across the whole strip, the others half way.
                let w = if m % 5 == 0 { 1.5 } else { 0.6 };
                vec![[x, -w, 0.0], [x, w, 0.0]]
            })
            .collect();
        let pace = (target * t as f64 * dt) as f32 - shift;
        self.stream
            .log(format!("{base}/marks"), &lines(marks, MARK_GREY, 0.015))
            .map_err(|e| self.err(e))?;
        self.stream
            .log(
                format!("{base}/pace"),
                &lines(vec![vec![[pace, 0.0, 0.0], [pace, 0.0, 1.2]]], TARGET_GOLD, 0.04),
            )
            .map_err(|e| self.err(e))
    }

    /// Every geom of `data` at its pose at step `t` under `base` (capsules, boxes and
    /// spheres/ellipsoids; the plane is left to the floor marks), in the scene's frame,
    /// coloured as `run`'s learner.
    /// `dt` is the env step's duration, in seconds.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn scene(
        &self,
        run: &str,
        base: &str,
        kind: EnvKind,
        t: usize,
        dt: f64,
        data: &Data,
        theta: &[f64],
    ) -> Result<()> {
        let model = data.model();
        let (sizes, rgba) = (model.geom_size(), model.geom_rgba());
        let (pos, mat) = (data.geom_xpos(), data.geom_xmat());
        let shift = frame_shift(kind, data);
        let mut capsules = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut boxes = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut balls = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        // A styled run's robot takes its learner's colour, as in the plots.
        let own = self
            .styles
            .get(run)
            .map(|(_, [r, g, b])| rerun::Color::from_rgb(*r, *g, *b));
        for g in 0..model.ngeom() {
            let q = rerun::Quaternion::from_xyzw(quat_from_mat(&mat[g]));
            let c = rgba[g].map(|x| (x.clamp(0.0, 1.0) * 255.0) as u8);
            let color = own.unwrap_or(rerun::Color::from_unmultiplied_rgba(c[0], c[1], c[2], c[3]));
            let p = [pos[g][0] as f32 - shift, pos[g][1] as f32, pos[g][2] as f32];
            let s = sizes[g].map(|x| x as f32);
            match model.geom_type(g) {
                GeomType::Capsule | GeomType::Cylinder => {
                    // rerun's capsule runs from its translation along local +z; MuJoCo's is
                    // centred with half-length s[1] along its local z.
                    let axis = [mat[g][2], mat[g][5], mat[g][8]].map(|x| x as f32);
                    let start = [0, 1, 2].map(|k| p[k] - axis[k] * s[1]);
                    capsules.0.push(2.0 * s[1]);
                    capsules.1.push(s[0]);
                    capsules.2.push(start);
                    capsules.3.push(q);
                    capsules.4.push(color);
                }
                GeomType::Box => {
                    boxes.0.push(p);
                    boxes.1.push(s);
                    boxes.2.push(q);
                    boxes.3.push(color);
                }
                GeomType::Sphere | GeomType::Ellipsoid => {
                    let radii = if model.geom_type(g) == GeomType::Sphere {
                        [s[0]; 3]
                    } else {
                        s
                    };
                    balls.0.push(p);
                    balls.1.push(radii);
                    balls.2.push(q);
                    balls.3.push(color);
                }
                GeomType::Plane | GeomType::Other => {}
            }
        }
        self.at("step", t);
        let log =
            |entity: String, value: &dyn rerun::AsComponents| self.stream.log(entity, value).map_err(|e| self.err(e));
        if !capsules.0.is_empty() {
            log(
                format!("{base}/robot/capsules"),
                &rerun::Capsules3D::from_lengths_and_radii(capsules.0, capsules.1)
                    .with_translations(capsules.2)
                    .with_quaternions(capsules.3)
                    .with_colors(capsules.4)
                    .with_fill_mode(rerun::FillMode::Solid),
            )?;
        }
        if !boxes.0.is_empty() {
            log(
                format!("{base}/robot/boxes"),
                &rerun::Boxes3D::from_centers_and_half_sizes(boxes.0, boxes.1)
                    .with_quaternions(boxes.2)
                    .with_colors(boxes.3)
                    .with_fill_mode(rerun::FillMode::Solid),
            )?;
        }
        if !balls.0.is_empty() {
            log(
                format!("{base}/robot/spheres"),
                &rerun::Ellipsoids3D::from_centers_and_half_sizes(balls.0, balls.1)
                    .with_quaternions(balls.2)
                    .with_colors(balls.3)
                    .with_fill_mode(rerun::FillMode::Solid),
            )?;
        }
        if kind == EnvKind::HalfCheetahSpeed {
            self.moving_marks(base, shift, t, dt, theta.first().copied().unwrap_or(0.0))?;
        }
        Ok(())
    }
}

/// Unit quaternion `[x, y, z, w]` of a row-major 3×3 rotation matrix (MuJoCo's `xmat`).
pub(crate) fn quat_from_mat(m: &[f64; 9]) -> [f32; 4] {
    let rotation = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_row_slice(m));
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rotation);
    [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternions_match_their_rotation_matrices() {
        // 90° about z: x → y.
        let q = quat_from_mat(&[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        for (a, b) in q.iter().zip([0.0, 0.0, h, h]) {
            assert!((a - b).abs() < 1e-6, "{q:?}");
        }
        // 180° about x exercises the non-positive-trace branch.
        let q = quat_from_mat(&[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]);
        assert!((q[0].abs() - 1.0).abs() < 1e-6, "{q:?}");
    }
}
