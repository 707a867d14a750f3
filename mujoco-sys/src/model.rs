use crate::version::{check_version, HEADER_VERSION};
use crate::{ffi, MjError};
use std::alloc::{alloc_zeroed, dealloc, Layout};
use std::cell::RefCell;
use std::ffi::{c_char, c_int, CStr, CString};
use std::ptr::NonNull;
use std::sync::{Arc, OnceLock};

// ---------------------------------------------------------------------------------------
// Error and warning hooks
// ---------------------------------------------------------------------------------------

thread_local! {
    /// Text of the last MuJoCo warning raised on this thread (warnings are raised by the
    /// thread that steps the simulation, so a thread-local pairs them with the right `Data`).
    static LAST_WARNING: RefCell<Option<String>> = const { RefCell::new(None) };
}

unsafe extern "C" fn on_warning(msg: *const c_char) {
    if msg.is_null() {
        return;
    }
    // SAFETY: MuJoCo passes a NUL-terminated message that lives for the call.
    let text = unsafe { CStr::from_ptr(msg) }.to_string_lossy().into_owned();
    LAST_WARNING.with(|w| *w.borrow_mut() = Some(text));
}

unsafe extern "C" fn on_error(msg: *const c_char) {
    let text = if msg.is_null() {
        "unknown error".to_string()
    } else {
        // SAFETY: as above.
        unsafe { CStr::from_ptr(msg) }.to_string_lossy().into_owned()
    };
    // MuJoCo's own default would print, wait for Enter and exit; returning would let the
    // engine continue in a broken state. One line and a non-zero exit is the honest option.
    eprintln!("error: MuJoCo fatal error: {text} (this is a bug in the model or the program; please report it)");
    std::process::exit(3);
}

/// Routes MuJoCo's warnings to [`Data::take_warning`] instead of a `MUJOCO_LOG.TXT` file in
/// the working directory, and its fatal errors to one line on stderr.
fn install_hooks() {
    // SAFETY: the hooks are plain global function pointers; they are set once, before any
    // model is loaded (ensure_version runs inside a OnceLock), and never changed again.
    unsafe {
        ffi::mju_user_warning = Some(on_warning);
        ffi::mju_user_error = Some(on_error);
    }
}

/// Checks the loaded library once per process and installs MuJoCo's error and warning
/// hooks. Every entry point of the safe layer calls this first.
pub fn ensure_version() -> Result<(), MjError> {
    static CHECKED: OnceLock<Result<(), MjError>> = OnceLock::new();
    CHECKED
        .get_or_init(|| {
            // SAFETY: mj_version takes no arguments and only returns a constant.
            let library = unsafe { ffi::mj_version() };
            check_version(HEADER_VERSION, library)?;
            install_hooks();
            Ok(())
        })
        .clone()
}

// ---------------------------------------------------------------------------------------
// Model
// ---------------------------------------------------------------------------------------

/// A compiled MuJoCo model. Immutable after loading, so it is `Send + Sync` and shared by
/// every `Data` (and every thread) that simulates it.
pub struct Model {
    ptr: NonNull<ffi::mjModel>,
}

// SAFETY: the safe layer never mutates an mjModel after mj_loadXML returns, and MuJoCo only
// reads the model during simulation, so concurrent shared access is sound.
unsafe impl Send for Model {}
unsafe impl Sync for Model {}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: ptr came from mj_loadXML and is freed exactly once.
        unsafe { ffi::mj_deleteModel(self.ptr.as_ptr()) }
    }
}

/// The shape of a geom, as far as a viewer needs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GeomType {
    Plane,
    Sphere,
    Capsule,
    Ellipsoid,
    Cylinder,
    Box,
    Other,
}

/// Kinds of MuJoCo warnings that mean the simulation can no longer be trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Warning {
    Inertia,
    ContactFull,
    ConstraintFull,
    BadQpos,
    BadQvel,
    BadQacc,
    BadCtrl,
}

impl Warning {
    const ALL: [(Warning, u32); 7] = [
        (Warning::Inertia, ffi::mjWARN_INERTIA),
        (Warning::ContactFull, ffi::mjWARN_CONTACTFULL),
        (Warning::ConstraintFull, ffi::mjWARN_CNSTRFULL),
        (Warning::BadQpos, ffi::mjWARN_BADQPOS),
        (Warning::BadQvel, ffi::mjWARN_BADQVEL),
        (Warning::BadQacc, ffi::mjWARN_BADQACC),
        (Warning::BadCtrl, ffi::mjWARN_BADCTRL),
    ];
}

impl Model {
    /// Compiles a model from MJCF text. A malformed or invalid model is an error carrying
    /// MuJoCo's own message, never a crash or a process exit.
    pub fn from_xml_str(xml: &str) -> Result<Arc<Model>, MjError> {
        ensure_version()?;
        if xml.trim().is_empty() {
            return Err(MjError::Load("the XML text is empty".into()));
        }
        let size = c_int::try_from(xml.len()).map_err(|_| MjError::Load("the XML text is larger than 2 GiB".into()))?;
        let name = c"model.xml";
        let mut error = vec![0 as c_char; 1024];

        // mjVFS is ~2 MB (fixed tables of file names): allocate it on the heap.
        let layout = Layout::new::<ffi::mjVFS>();
        // SAFETY: the layout is non-zero sized; the VFS is initialised by mj_defaultVFS,
        // filled through MuJoCo's own API, freed by mj_deleteVFS and then deallocated.
        let model = unsafe {
            let vfs = alloc_zeroed(layout) as *mut ffi::mjVFS;
            if vfs.is_null() {
                return Err(MjError::Load("out of memory allocating the virtual file system".into()));
            }
            ffi::mj_defaultVFS(vfs);
            let model = if ffi::mj_makeEmptyFileVFS(vfs, name.as_ptr(), size) != 0 {
                Err(MjError::Load("MuJoCo's virtual file system refused the file".into()))
            } else {
                let idx = ffi::mj_findFileVFS(vfs, name.as_ptr());
                let dst = (*vfs).filedata[idx as usize] as *mut u8;
                std::ptr::copy_nonoverlapping(xml.as_ptr(), dst, xml.len());
                let m = ffi::mj_loadXML(name.as_ptr(), vfs, error.as_mut_ptr(), error.len() as c_int);
                NonNull::new(m).ok_or_else(|| {
                    let text = CStr::from_ptr(error.as_ptr()).to_string_lossy().trim().to_string();
                    MjError::Load(if text.is_empty() { "unknown error".into() } else { text })
                })
            };
            ffi::mj_deleteVFS(vfs);
            dealloc(vfs as *mut u8, layout);
            model?
        };
        Ok(Arc::new(Model { ptr: model }))
    }

    fn raw(&self) -> &ffi::mjModel {
        // SAFETY: ptr is valid for the lifetime of self and never mutated.
        unsafe { self.ptr.as_ref() }
    }

    pub fn nq(&self) -> usize {
        self.raw().nq as usize
    }
    pub fn nv(&self) -> usize {
        self.raw().nv as usize
    }
    pub fn nu(&self) -> usize {
        self.raw().nu as usize
    }
    pub fn nbody(&self) -> usize {
        self.raw().nbody as usize
    }
    pub fn ngeom(&self) -> usize {
        self.raw().ngeom as usize
    }
    /// Simulation timestep in seconds.
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }
    /// Whether the model integrates with RK4.
    pub fn uses_rk4(&self) -> bool {
        self.raw().opt.integrator == ffi::mjINT_RK4 as c_int
    }
    /// Gravity vector.
    pub fn gravity(&self) -> [f64; 3] {
        self.raw().opt.gravity
    }

    /// Reference configuration (`qpos0`).
    pub fn qpos0(&self) -> &[f64] {
        // SAFETY: MuJoCo allocates nq entries for qpos0.
        unsafe { slice(self.raw().qpos0, self.nq()) }
    }
    /// Control range per actuator (`[lo, hi]`).
    pub fn actuator_ctrlrange(&self) -> &[[f64; 2]] {
        // SAFETY: nu × 2 entries.
        unsafe { slice(self.raw().actuator_ctrlrange as *const [f64; 2], self.nu()) }
    }
    /// Gear ratio of each actuator (first of its six gear entries).
    pub fn actuator_gear(&self) -> Vec<f64> {
        // SAFETY: nu × 6 entries.
        let gear: &[[f64; 6]] = unsafe { slice(self.raw().actuator_gear as *const [f64; 6], self.nu()) };
        gear.iter().map(|g| g[0]).collect()
    }
    /// Mass of each body.
    pub fn body_mass(&self) -> &[f64] {
        // SAFETY: nbody entries.
        unsafe { slice(self.raw().body_mass, self.nbody()) }
    }
    /// Range of each joint (`[lo, hi]`, radians for hinges).
    pub fn jnt_range(&self) -> &[[f64; 2]] {
        // SAFETY: njnt × 2 entries.
        unsafe { slice(self.raw().jnt_range as *const [f64; 2], self.raw().njnt as usize) }
    }
    /// Shape of each geom.
    pub fn geom_type(&self, geom: usize) -> GeomType {
        // SAFETY: ngeom entries; index checked by the slice.
        let t = unsafe { slice(self.raw().geom_type, self.ngeom()) }[geom] as u32;
        match t {
            ffi::mjGEOM_PLANE => GeomType::Plane,
            ffi::mjGEOM_SPHERE => GeomType::Sphere,
            ffi::mjGEOM_CAPSULE => GeomType::Capsule,
            ffi::mjGEOM_ELLIPSOID => GeomType::Ellipsoid,
            ffi::mjGEOM_CYLINDER => GeomType::Cylinder,
            ffi::mjGEOM_BOX => GeomType::Box,
            _ => GeomType::Other,
        }
    }
    /// Size parameters of each geom (meaning depends on the type: radius, half-length, …).
    pub fn geom_size(&self) -> &[[f64; 3]] {
        // SAFETY: ngeom × 3 entries.
        unsafe { slice(self.raw().geom_size as *const [f64; 3], self.ngeom()) }
    }
    /// Colour of each geom (RGBA).
    pub fn geom_rgba(&self) -> &[[f32; 4]] {
        // SAFETY: ngeom × 4 entries.
        unsafe { slice(self.raw().geom_rgba as *const [f32; 4], self.ngeom()) }
    }

    /// Index of a named body.
    pub fn body_id(&self, name: &str) -> Result<usize, MjError> {
        self.name_to_id(ffi::mjOBJ_BODY, "body", name)
    }
    /// Index of a named geom.
    pub fn geom_id(&self, name: &str) -> Result<usize, MjError> {
        self.name_to_id(ffi::mjOBJ_GEOM, "geom", name)
    }
    /// Name of a body (empty when unnamed).
    pub fn body_name(&self, body: usize) -> String {
        self.id_to_name(ffi::mjOBJ_BODY, body)
    }
    /// Name of a geom (empty when unnamed).
    pub fn geom_name(&self, geom: usize) -> String {
        self.id_to_name(ffi::mjOBJ_GEOM, geom)
    }

    fn name_to_id(&self, obj: u32, kind: &'static str, name: &str) -> Result<usize, MjError> {
        let unknown = || MjError::UnknownName {
            kind,
            name: name.to_string(),
        };
        let c = CString::new(name).map_err(|_| unknown())?;
        // SAFETY: valid model pointer and NUL-terminated name.
        let id = unsafe { ffi::mj_name2id(self.ptr.as_ptr(), obj as c_int, c.as_ptr()) };
        usize::try_from(id).map_err(|_| unknown())
    }

    fn id_to_name(&self, obj: u32, id: usize) -> String {
        // SAFETY: mj_id2name returns NULL for out-of-range ids or a pointer into the model.
        let p = unsafe { ffi::mj_id2name(self.ptr.as_ptr(), obj as c_int, id as c_int) };
        if p.is_null() {
            String::new()
        } else {
            // SAFETY: names in the model are NUL-terminated and live as long as the model.
            unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
        }
    }
}

/// A slice over MuJoCo-owned memory.
///
/// # Safety
/// `ptr` must point to `len` initialised values that outlive the returned borrow.
unsafe fn slice<'a, T>(ptr: *const T, len: usize) -> &'a [T] {
    if len == 0 {
        &[]
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts(ptr, len) }
    }
}

/// Mutable counterpart of [`slice`].
///
/// # Safety
/// As [`slice`], and no other reference to the memory may exist for the borrow.
unsafe fn slice_mut<'a, T>(ptr: *mut T, len: usize) -> &'a mut [T] {
    if len == 0 {
        &mut []
    } else {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(ptr, len) }
    }
}

// ---------------------------------------------------------------------------------------
// Data
// ---------------------------------------------------------------------------------------

/// Simulation state of one model. Each environment owns one; it moves between threads but
/// is never shared.
pub struct Data {
    model: Arc<Model>,
    ptr: NonNull<ffi::mjData>,
    /// Warning counters at the last `take_warning` call.
    seen_warnings: [c_int; ffi::mjNWARNING as usize],
}

// SAFETY: an mjData is only touched through &mut self (or &self for reads); moving it to
// another thread is fine, sharing it is not (hence no Sync).
unsafe impl Send for Data {}

impl Drop for Data {
    fn drop(&mut self) {
        // SAFETY: ptr came from mj_makeData and is freed exactly once.
        unsafe { ffi::mj_deleteData(self.ptr.as_ptr()) }
    }
}

impl Data {
    /// Allocates simulation state for `model`, at its reference configuration.
    pub fn new(model: &Arc<Model>) -> Data {
        // SAFETY: a valid model; mj_makeData only fails on allocation failure, which goes
        // through mju_error (our hook exits with a message).
        let raw = unsafe { ffi::mj_makeData(model.ptr.as_ptr()) };
        let ptr = NonNull::new(raw).unwrap_or_else(|| {
            eprintln!("error: MuJoCo could not allocate simulation data (out of memory)");
            std::process::exit(3)
        });
        Data {
            model: Arc::clone(model),
            ptr,
            seen_warnings: [0; ffi::mjNWARNING as usize],
        }
    }

    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    fn raw(&self) -> &ffi::mjData {
        // SAFETY: valid for the lifetime of self.
        unsafe { self.ptr.as_ref() }
    }

    /// One physics step (`mj_step`).
    pub fn step(&mut self) {
        // SAFETY: model and data belong together (Data::new) and are both valid.
        unsafe { ffi::mj_step(self.model.ptr.as_ptr(), self.ptr.as_ptr()) }
    }

    /// Recomputes all derived quantities from the state (`mj_forward`).
    pub fn forward(&mut self) {
        // SAFETY: as in step.
        unsafe { ffi::mj_forward(self.model.ptr.as_ptr(), self.ptr.as_ptr()) }
    }

    /// Computes `cfrc_ext` and the other post-constraint body forces (`mj_rnePostConstraint`).
    pub fn rne_post_constraint(&mut self) {
        // SAFETY: as in step.
        unsafe { ffi::mj_rnePostConstraint(self.model.ptr.as_ptr(), self.ptr.as_ptr()) }
    }

    /// Resets to the reference configuration with zero velocity (`mj_resetData`).
    pub fn reset(&mut self) {
        // SAFETY: as in step.
        unsafe { ffi::mj_resetData(self.model.ptr.as_ptr(), self.ptr.as_ptr()) }
        self.seen_warnings = [0; ffi::mjNWARNING as usize];
    }

    /// Simulation time in seconds.
    pub fn time(&self) -> f64 {
        self.raw().time
    }

    pub fn qpos(&self) -> &[f64] {
        // SAFETY: nq entries, borrowed from self.
        unsafe { slice(self.raw().qpos, self.model.nq()) }
    }
    pub fn qpos_mut(&mut self) -> &mut [f64] {
        // SAFETY: nq entries, exclusively borrowed from self.
        unsafe { slice_mut(self.raw().qpos, self.model.nq()) }
    }
    pub fn qvel(&self) -> &[f64] {
        // SAFETY: nv entries.
        unsafe { slice(self.raw().qvel, self.model.nv()) }
    }
    pub fn qvel_mut(&mut self) -> &mut [f64] {
        // SAFETY: nv entries, exclusive.
        unsafe { slice_mut(self.raw().qvel, self.model.nv()) }
    }
    pub fn ctrl(&self) -> &[f64] {
        // SAFETY: nu entries.
        unsafe { slice(self.raw().ctrl, self.model.nu()) }
    }
    pub fn ctrl_mut(&mut self) -> &mut [f64] {
        // SAFETY: nu entries, exclusive.
        unsafe { slice_mut(self.raw().ctrl, self.model.nu()) }
    }
    /// World position of each body's frame.
    pub fn xpos(&self) -> &[[f64; 3]] {
        // SAFETY: nbody × 3 entries.
        unsafe { slice(self.raw().xpos as *const [f64; 3], self.model.nbody()) }
    }
    /// World orientation of each body (unit quaternion w, x, y, z).
    pub fn xquat(&self) -> &[[f64; 4]] {
        // SAFETY: nbody × 4 entries.
        unsafe { slice(self.raw().xquat as *const [f64; 4], self.model.nbody()) }
    }
    /// External contact wrench on each body (torque, force), valid after
    /// [`Data::rne_post_constraint`].
    pub fn cfrc_ext(&self) -> &[[f64; 6]] {
        // SAFETY: nbody × 6 entries.
        unsafe { slice(self.raw().cfrc_ext as *const [f64; 6], self.model.nbody()) }
    }
    /// World position of each geom.
    pub fn geom_xpos(&self) -> &[[f64; 3]] {
        // SAFETY: ngeom × 3 entries.
        unsafe { slice(self.raw().geom_xpos as *const [f64; 3], self.model.ngeom()) }
    }
    /// World orientation of each geom (row-major 3×3 rotation matrix).
    pub fn geom_xmat(&self) -> &[[f64; 9]] {
        // SAFETY: ngeom × 9 entries.
        unsafe { slice(self.raw().geom_xmat as *const [f64; 9], self.model.ngeom()) }
    }
    /// Number of active contacts.
    pub fn ncon(&self) -> usize {
        self.raw().ncon as usize
    }

    /// The first warning MuJoCo raised since the last call (or the last reset), with its
    /// message when one was delivered on this thread. MuJoCo silently resets the state
    /// after a bad acceleration, so callers must check this after every step.
    pub fn take_warning(&mut self) -> Option<(Warning, String)> {
        let counts = self.raw().warning.map(|w| w.number);
        let mut found = None;
        for (kind, idx) in Warning::ALL {
            let i = idx as usize;
            if counts[i] > self.seen_warnings[i] && found.is_none() {
                found = Some(kind);
            }
        }
        self.seen_warnings = counts;
        let kind = found?;
        let text = LAST_WARNING.with(|w| w.borrow_mut().take()).unwrap_or_default();
        Some((kind, text))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PENDULUM: &str = r#"
<mujoco>
  <option timestep="0.01"/>
  <worldbody>
    <body name="pole" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.05" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="hinge" gear="2" ctrlrange="-1 1" ctrllimited="true"/></actuator>
</mujoco>"#;

    #[test]
    fn loads_a_model_and_reports_its_sizes() {
        let m = Model::from_xml_str(PENDULUM).unwrap();
        assert_eq!((m.nq(), m.nv(), m.nu(), m.nbody(), m.ngeom()), (1, 1, 1, 2, 1));
        assert_eq!(m.timestep(), 0.01);
        assert_eq!(m.actuator_ctrlrange(), &[[-1.0, 1.0]]);
        assert_eq!(m.actuator_gear(), vec![2.0]);
        assert_eq!(m.body_id("pole").unwrap(), 1);
        assert_eq!(m.body_name(1), "pole");
        assert_eq!(m.geom_type(m.geom_id("rod").unwrap()), GeomType::Capsule);
        assert!(m.body_id("nope").is_err());
        assert!(!m.uses_rk4());
    }

    #[test]
    fn broken_xml_is_an_error_with_mujocos_message() {
        let err = Model::from_xml_str("<mujoco><worldbody><body></mujoco>").err().unwrap();
        let MjError::Load(text) = &err else {
            panic!("wrong error {err:?}")
        };
        assert!(!text.is_empty());
        assert!(Model::from_xml_str("").is_err());
        let err = Model::from_xml_str("<mujoco><worldbody><geom type=\"sphere\"/></worldbody></mujoco>")
            .err()
            .unwrap();
        assert!(err.to_string().contains("size"), "{err}");
    }

    #[test]
    fn stepping_moves_the_state_and_reset_restores_it() {
        let m = Model::from_xml_str(PENDULUM).unwrap();
        let mut d = Data::new(&m);
        d.qpos_mut()[0] = 0.3;
        for _ in 0..10 {
            d.step();
        }
        assert!((d.time() - 0.1).abs() < 1e-12);
        assert!(d.qvel()[0] != 0.0, "gravity must swing the pole");
        d.forward();
        assert_eq!(d.xpos().len(), 2);
        assert_eq!(d.geom_xmat().len(), 1);
        d.rne_post_constraint();
        assert_eq!(d.cfrc_ext().len(), 2);
        d.reset();
        assert_eq!((d.qpos()[0], d.qvel()[0], d.time()), (0.0, 0.0, 0.0));
    }

    #[test]
    fn a_diverging_state_raises_a_warning() {
        let m = Model::from_xml_str(PENDULUM).unwrap();
        let mut d = Data::new(&m);
        d.qvel_mut()[0] = f64::NAN;
        d.step();
        let (kind, _) = d.take_warning().expect("NaN velocity must warn");
        assert!(matches!(kind, Warning::BadQvel | Warning::BadQacc), "{kind:?}");
        d.step();
        assert!(d.take_warning().is_none(), "the warning is reported once");
    }

    #[test]
    fn model_is_shared_across_threads() {
        let m = Model::from_xml_str(PENDULUM).unwrap();
        let handles: Vec<_> = (0..2)
            .map(|_| {
                let m = Arc::clone(&m);
                std::thread::spawn(move || {
                    let mut d = Data::new(&m);
                    d.qpos_mut()[0] = 0.5;
                    for _ in 0..100 {
                        d.step();
                    }
                    d.qpos()[0]
                })
            })
            .collect();
        let results: Vec<f64> = handles.into_iter().map(|h| h.join().unwrap()).collect();
        assert_eq!(results[0].to_bits(), results[1].to_bits());
    }
}
