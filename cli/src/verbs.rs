//! Command-line interface: one subcommand per party's verb.

use std::{
    path::{Path, PathBuf},
    process::ExitCode,
};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use crypt3d_core::PrimeKind;
use crypt3d_format::Layout;
use crypt3d_render::{
    Camera, Classified, Projection, Shading, TransferFunction, View, classify,
    messages::ColourPredecryption, shepp_logan,
};

use crypt3d_protocol::{
    Kma, Mapped, PendingFile, PrivateCloudDir, PublicCloudDir, UserDir, fsio, os_rng, outsourcer,
    public::volume_file_bits, user::MAX_MESSAGE, with_size,
};

use crate::{image_io, inspect, progress::Progress};

/// 3dcrypt: privacy-preserving volume rendering in the cloud.
#[derive(Debug, Parser)]
#[command(name = "3dcrypt", version, about)]
pub struct Cli {
    /// Silence progress bars.
    #[arg(long, global = true)]
    pub quiet: bool,
    /// Overwrite outputs that exist already (never an input or a key file).
    #[arg(long, global = true)]
    pub force: bool,
    #[command(subcommand)]
    pub cmd: Cmd,
}

/// Randomness layout of an encrypted volume.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LayoutArg {
    /// One e1 per volume (the paper's layout; leaks plaintext differences).
    Shared,
    /// Fresh e1 per voxel (semantically secure; twice the size).
    PerVoxel,
}

impl From<LayoutArg> for Layout {
    fn from(l: LayoutArg) -> Self {
        match l {
            LayoutArg::Shared => Layout::SharedE1,
            LayoutArg::PerVoxel => Layout::PerVoxelE1,
        }
    }
}

/// Where the public cloud pre-decrypts the colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PredecryptionArg {
    /// Every colour sample, during rendering (SPEC §3).
    PerSample,
    /// Once per pixel, after compositing (per-voxel layout only; one more
    /// hop: private cloud → public cloud `predecrypt` → user).
    PerPixel,
}

impl From<PredecryptionArg> for ColourPredecryption {
    fn from(p: PredecryptionArg) -> Self {
        match p {
            PredecryptionArg::PerSample => ColourPredecryption::PerSample,
            PredecryptionArg::PerPixel => ColourPredecryption::PerPixel,
        }
    }
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Cmd {
    /// Key management authority: params, users, revocation.
    Kma {
        #[command(subcommand)]
        cmd: KmaCmd,
    },
    /// Volume outsourcer: read, classify, shade and encrypt a volume.
    Pack(PackArgs),
    /// Public cloud: re-encrypt a packed volume into the Volume Store.
    Store {
        /// The public cloud's directory.
        #[arg(long)]
        public: PathBuf,
        /// Name to store the volume under.
        #[arg(long)]
        volume: String,
        /// Users (besides the owner) allowed to render it.
        #[arg(long)]
        allow: Vec<String>,
        /// Replace a stored volume of that name (same owner only; its
        /// access list is kept).
        #[arg(long)]
        replace: bool,
        /// The packed (user-encrypted) volume file.
        file: PathBuf,
    },
    /// Public cloud: change a stored volume's access policy.
    Policy {
        /// The public cloud's directory.
        #[arg(long)]
        public: PathBuf,
        /// The stored volume.
        #[arg(long)]
        volume: String,
        /// Users to allow.
        #[arg(long)]
        allow: Vec<String>,
        /// Users to deny.
        #[arg(long)]
        deny: Vec<String>,
    },
    /// Image user: make a render request (and keep its secret pending state).
    Request(RequestArgs),
    /// Public cloud: answer a render request with a partial render.
    Render {
        /// The public cloud's directory.
        #[arg(long)]
        public: PathBuf,
        /// The stored volume.
        #[arg(long)]
        volume: String,
        /// The request file.
        #[arg(long)]
        request: PathBuf,
        /// Where to write the partial render (for the private cloud).
        #[arg(long)]
        out: PathBuf,
    },
    /// Private cloud: composite a partial render into an encrypted image.
    Finish {
        /// The private cloud's directory.
        #[arg(long)]
        private: PathBuf,
        /// The partial render.
        #[arg(long = "in")]
        input: PathBuf,
        /// Where to write the encrypted image (for the user).
        #[arg(long)]
        out: PathBuf,
        /// Per-pixel colour pre-decryption: where to write the pixels (for
        /// the public cloud's `predecrypt`).
        #[arg(long)]
        pixels_out: Option<PathBuf>,
    },
    /// Public cloud: pre-decrypt the pixels of a per-pixel render it made.
    Predecrypt {
        /// The public cloud's directory.
        #[arg(long)]
        public: PathBuf,
        /// The pixels from the private cloud's `finish --pixels-out`.
        #[arg(long = "in")]
        input: PathBuf,
        /// Where to write the pre-decrypted pixels (for the user).
        #[arg(long)]
        out: PathBuf,
    },
    /// Image user: decrypt an encrypted image into a PNG.
    Decrypt {
        /// The user's key directory.
        #[arg(long)]
        keys: PathBuf,
        /// The pending request written by `request`.
        #[arg(long)]
        pending: PathBuf,
        /// The encrypted image.
        #[arg(long = "in")]
        input: PathBuf,
        /// Per-pixel colour pre-decryption: the public cloud's pre-decrypted pixels.
        #[arg(long)]
        pixels: Option<PathBuf>,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Check a volume file completely: exit 0 if valid, 1 with the reason if not.
    Verify {
        /// The file.
        file: PathBuf,
    },
    /// Show a volume file's header, sizes, layout and owner.
    Inspect {
        /// The file.
        file: PathBuf,
    },
    /// Run the whole multi-party flow on a built-in phantom (or a real volume).
    Demo(crate::demo::DemoArgs),
    /// Measure every party's cost per item, next to the paper's numbers.
    Bench(crate::bench::BenchArgs),
    /// Recover V' from a shared-e1 volume file alone (the layout's leak, demonstrated).
    Attack {
        /// The volume file (as the public cloud stores it, or as packed).
        file: PathBuf,
        /// Where to write V' as raw RGBA u8, x fastest.
        #[arg(long)]
        out: PathBuf,
        /// A voxel whose plaintext is known (default: the corner, usually air).
        #[arg(long, value_delimiter = ',', default_values_t = [0u64, 0, 0])]
        known_voxel: Vec<u64>,
        /// Its RGBA (default transparent black).
        #[arg(long, value_delimiter = ',', default_values_t = [0u8, 0, 0, 0])]
        known_rgba: Vec<u8>,
    },
}

/// KMA subcommands.
#[derive(Debug, Subcommand)]
pub enum KmaCmd {
    /// Generate params and master secrets for both instances.
    Init {
        /// The KMA's directory.
        #[arg(long)]
        dir: PathBuf,
        /// Bits of n.
        #[arg(long, default_value_t = 2048, value_parser = parse_bits)]
        modulus_bits: u32,
        /// Plain primes instead of safe primes (faster, for tests).
        #[arg(long)]
        plain_primes: bool,
    },
    /// Split keys for a new user.
    AddUser {
        /// The KMA's directory.
        #[arg(long)]
        dir: PathBuf,
        /// The user's id.
        #[arg(long)]
        user: String,
        /// Where the user's keys go.
        #[arg(long)]
        user_dir: PathBuf,
        /// The public cloud's directory (server-side keys).
        #[arg(long)]
        public: PathBuf,
        /// The private cloud's directory (the user's opacity key, for image users).
        #[arg(long)]
        private: Option<PathBuf>,
    },
    /// Revoke a user: delete their server-side keys (nothing is re-encrypted).
    Revoke {
        /// The KMA's directory.
        #[arg(long)]
        dir: PathBuf,
        /// The user's id.
        #[arg(long)]
        user: String,
        /// The public cloud's directory.
        #[arg(long)]
        public: PathBuf,
        /// The private cloud's directory (its copy of the user's opacity key
        /// is deleted too).
        #[arg(long)]
        private: Option<PathBuf>,
        /// Revoke at the public cloud only, leaving the opacity key at the
        /// private cloud.
        #[arg(long, conflicts_with = "private")]
        public_only: bool,
    },
}

/// Where a volume comes from.
#[derive(Debug, Args)]
pub struct InputArgs {
    /// A volume file: .nii, .nii.gz, .nrrd, .nhdr, or raw with a `FILE.json` sidecar.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Use the built-in Shepp–Logan phantom of this size instead.
    #[arg(long)]
    pub phantom: Option<usize>,
    /// Transfer function: a preset (phantom, ct-skin, ct-bone, mri-head) or a file.
    #[arg(long)]
    pub tf: Option<String>,
    /// No shading.
    #[arg(long)]
    pub no_shading: bool,
}

/// `pack` arguments.
#[derive(Debug, Args)]
pub struct PackArgs {
    #[command(flatten)]
    pub input: InputArgs,
    /// The outsourcing user's key directory.
    #[arg(long)]
    pub keys: PathBuf,
    /// The outsourcing user's id.
    #[arg(long)]
    pub user: String,
    /// Randomness layout.
    #[arg(long, value_enum, default_value_t = LayoutArg::Shared)]
    pub layout: LayoutArg,
    /// The encrypted volume file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// The view of a request.
#[derive(Debug, Clone, Args)]
pub struct ViewArgs {
    /// Image width.
    #[arg(long, default_value_t = 256)]
    pub width: u32,
    /// Image height.
    #[arg(long, default_value_t = 256)]
    pub height: u32,
    /// Orbit azimuth in degrees.
    #[arg(long, default_value_t = 30.0, allow_hyphen_values = true)]
    pub azimuth: f64,
    /// Orbit elevation in degrees.
    #[arg(long, default_value_t = 20.0, allow_hyphen_values = true)]
    pub elevation: f64,
    /// Camera distance in volume diagonals.
    #[arg(long, default_value_t = 1.1)]
    pub distance: f64,
    /// Vertical field of view (degrees); ignored with --ortho.
    #[arg(long, default_value_t = 40.0)]
    pub fov: f64,
    /// Orthographic projection with this view height (world units).
    #[arg(long)]
    pub ortho: Option<f64>,
    /// Sampling step along rays, in voxels.
    #[arg(long, default_value_t = 1.0)]
    pub step: f64,
    /// The volume's extent in world units (x,y,z), to aim the orbit.
    #[arg(long, value_delimiter = ',', default_values_t = [255.0, 255.0, 255.0])]
    pub extent: Vec<f64>,
}

impl ViewArgs {
    /// The view these arguments describe.
    pub fn view(&self) -> View {
        let projection = match self.ortho {
            Some(height) => Projection::Orthographic { height },
            None => Projection::Perspective {
                fov_y_degrees: self.fov,
            },
        };
        let e = [0, 1, 2].map(|i| self.extent.get(i).copied().unwrap_or(255.0));
        View {
            camera: Camera::orbit(e, self.azimuth, self.elevation, self.distance, projection),
            width: self.width,
            height: self.height,
            step: self.step,
        }
    }
}

/// `request` arguments.
#[derive(Debug, Args)]
pub struct RequestArgs {
    /// The user's key directory.
    #[arg(long)]
    pub keys: PathBuf,
    /// The user's id.
    #[arg(long)]
    pub user: String,
    #[command(flatten)]
    pub view: ViewArgs,
    /// Where the colour is pre-decrypted.
    #[arg(long, value_enum, default_value_t = PredecryptionArg::PerSample)]
    pub colour_predecryption: PredecryptionArg,
    /// The request to send to the public cloud.
    #[arg(long)]
    pub out: PathBuf,
    /// The pending state to keep (secret: holds the permutation seed).
    #[arg(long)]
    pub pending: PathBuf,
}

/// Reads and classifies the chosen input.
pub fn load_classified(
    a: &InputArgs,
    progress: &Progress,
) -> Result<(Classified, Vec<(String, String)>)> {
    let (vol, default_tf) = match (&a.input, a.phantom) {
        (Some(_), Some(_)) => bail!("give either --input or --phantom, not both"),
        (Some(p), None) => (crypt3d_readers::read_any(p)?, "mri-head"),
        (None, n) => (shepp_logan(n.unwrap_or(32)), "phantom"),
    };
    let tf = match a.tf.as_deref().unwrap_or(default_tf) {
        name if TransferFunction::preset(name).is_some() => {
            TransferFunction::preset(name).unwrap_or_else(TransferFunction::phantom)
        }
        path => {
            let text = std::fs::read_to_string(path).with_context(|| {
                format!("transfer function {path:?} is neither a preset nor a readable file")
            })?;
            TransferFunction::from_text(&text)?
        }
    };
    let shading = (!a.no_shading).then(Shading::default);
    let sp = progress.spinner("classifying");
    let v = classify(&vol, &tf, shading.as_ref())?;
    sp.finish_and_clear();
    let mut meta = vec![("transfer_function".to_string(), tf.to_text())];
    if let Some(s) = shading {
        meta.push(("shading".to_string(), s.to_text()));
    }
    Ok((v, meta))
}

/// Parses a modulus size: 1024, 2048 or 3072.
pub fn parse_bits(s: &str) -> std::result::Result<u32, String> {
    match s {
        "1024" => Ok(1024),
        "2048" => Ok(2048),
        "3072" => Ok(3072),
        _ => Err("must be 1024, 2048 or 3072".into()),
    }
}

fn read(path: &Path, what: &'static str, limit: u64) -> Result<Vec<u8>> {
    Ok(fsio::read_limited(path, what, limit)?)
}

/// The checks on a user-named output, before any work.
fn output(path: &Path, force: bool, inputs: &[(&Path, &'static str)]) -> Result<()> {
    Ok(fsio::check_output(path, force, inputs)?)
}

fn pack_sized<const H: usize, const L: usize, const W: usize>(
    a: &PackArgs,
    progress: &Progress,
) -> Result<()> {
    let user = UserDir::new(&a.keys);
    // The keys are checked (and belong to --user) before the volume is read.
    user.load::<H, L, W>(&a.user)?;
    let (v, meta) = load_classified(&a.input, progress)?;
    let layout: Layout = a.layout.into();
    if layout == Layout::SharedE1 {
        eprintln!(
            "warning: the shared-e1 layout lets anyone holding the file learn every plaintext difference \
             (and so the whole volume, given one known voxel); use --layout per-voxel for confidential data"
        );
    }
    let mut rng = os_rng()?;
    let bar = progress.bar(v.voxels.len() as u64, "encrypting voxels");
    outsourcer::pack::<H, L, W>(
        &v,
        &user,
        &a.user,
        layout,
        &meta,
        &a.out,
        &mut rng,
        |d, _| bar.set_position(d),
    )?;
    bar.finish_and_clear();
    Ok(())
}

fn kma_init_sized<const H: usize, const L: usize, const W: usize>(
    dir: &Path,
    plain: bool,
) -> Result<()> {
    let mut rng = os_rng()?;
    let kind = if plain {
        PrimeKind::Plain
    } else {
        PrimeKind::Safe
    };
    Kma::init::<H, L>(dir, kind, &mut rng)?;
    Ok(())
}

fn add_user_sized<const H: usize, const L: usize, const W: usize>(
    kma: &Kma,
    user: &str,
    user_dir: &Path,
    public: &Path,
    private: Option<&Path>,
) -> Result<()> {
    let mut rng = os_rng()?;
    let private = private.map(PrivateCloudDir::new);
    kma.add_user::<H, L, W>(
        user,
        &UserDir::new(user_dir),
        &PublicCloudDir::new(public),
        private.as_ref(),
        &mut rng,
    )?;
    Ok(())
}

fn revoke_sized<const H: usize, const L: usize, const W: usize>(
    kma: &Kma,
    user: &str,
    public: &Path,
    private: Option<&Path>,
) -> Result<()> {
    let private = private.map(PrivateCloudDir::new);
    kma.revoke::<W>(user, &PublicCloudDir::new(public), private.as_ref())?;
    Ok(())
}

fn request_sized<const H: usize, const L: usize, const W: usize>(a: &RequestArgs) -> Result<()> {
    let mut rng = os_rng()?;
    let (req, pending) = UserDir::new(&a.keys).request::<H, L, W>(
        &a.user,
        a.view.view(),
        a.colour_predecryption.into(),
        &mut rng,
    )?;
    fsio::write_atomic(&a.out, &req)?;
    pending.save(&a.pending, crypt3d_core::Params::<H, L>::MODULUS_BITS)?;
    Ok(())
}

fn decrypt_sized<const H: usize, const L: usize, const W: usize>(
    keys: &Path,
    pending: &Path,
    input: &Path,
    pixels: Option<&Path>,
    out: &Path,
) -> Result<()> {
    let p = PendingFile::load(pending, crypt3d_core::Params::<H, L>::MODULUS_BITS)?;
    let pixels = pixels
        .map(|p| read(p, "pre-decrypted pixels", MAX_MESSAGE))
        .transpose()?;
    let img = UserDir::new(keys).decrypt::<H, L, W>(
        &p,
        &read(input, "encrypted image", MAX_MESSAGE)?,
        pixels.as_deref(),
        [0, 0, 0],
    )?;
    image_io::write_png(out, &img)
}

fn finish_sized<const H: usize, const L: usize, const W: usize>(
    private: &Path,
    input: &Path,
    pixels_out: Option<&Path>,
    progress: impl FnMut(u64, u64),
) -> Result<crypt3d_protocol::private::Finished> {
    let mut rng = os_rng()?;
    Ok(PrivateCloudDir::new(private).finish::<H, L, W>(
        input,
        pixels_out.is_some(),
        &mut rng,
        progress,
    )?)
}

fn store_sized<const H: usize, const L: usize, const W: usize>(
    public: &Path,
    volume: &str,
    file: &Path,
    allow: &[String],
    replace: bool,
    progress: &Progress,
) -> Result<crypt3d_protocol::public::Stored> {
    let bar = progress.bar(0, "re-encrypting");
    let out =
        PublicCloudDir::new(public).store::<H, L, W>(volume, file, allow, replace, |d, t| {
            bar.set_length(t);
            bar.set_position(d);
        })?;
    bar.finish_and_clear();
    Ok(out)
}

fn render_sized<const H: usize, const L: usize, const W: usize>(
    public: &Path,
    volume: &str,
    request: &[u8],
    out: &Path,
    progress: impl FnMut(u64, u64),
) -> Result<u64> {
    Ok(PublicCloudDir::new(public).render::<H, L, W>(volume, request, out, progress)?)
}

fn predecrypt_sized<const H: usize, const L: usize, const W: usize>(
    public: &Path,
    pixels: &[u8],
    out: &Path,
) -> Result<u64> {
    Ok(PublicCloudDir::new(public).predecrypt::<H, L, W>(pixels, out)?)
}

fn message_bits(path: &Path) -> Result<u32> {
    use std::io::Read;
    let mut prefix = Vec::with_capacity(512);
    fsio::open_regular(path, "message")?
        .take(512)
        .read_to_end(&mut prefix)
        .with_context(|| format!("reading {}", path.display()))?;
    crypt3d_render::messages::peek_modulus_bits(&prefix)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

fn policy_line(p: &crypt3d_render::parties::AccessPolicy) -> String {
    let users: Vec<&str> = p.users().collect();
    if users.is_empty() {
        "nobody".into()
    } else {
        users.join(", ")
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    let progress = Progress::new(cli.quiet);
    let force = cli.force;
    match cli.cmd {
        Cmd::Kma { cmd } => match cmd {
            KmaCmd::Init {
                dir,
                modulus_bits,
                plain_primes,
            } => {
                let sp = progress.spinner("generating primes");
                with_size!(modulus_bits, kma_init_sized, (&dir, plain_primes))?;
                sp.finish_and_clear();
                println!(
                    "KMA initialised in {} ({modulus_bits}-bit n)",
                    dir.display()
                );
            }
            KmaCmd::AddUser {
                dir,
                user,
                user_dir,
                public,
                private,
            } => {
                let kma = Kma::open(&dir)?;
                with_size!(
                    kma.bits(),
                    add_user_sized,
                    (&kma, &user, &user_dir, &public, private.as_deref())
                )?;
                println!("user {user:?} added: keys in {}", user_dir.display());
            }
            KmaCmd::Revoke {
                dir,
                user,
                public,
                private,
                public_only,
            } => {
                if private.is_none() && !public_only {
                    return Err(crypt3d_protocol::Error::RevokeNeedsPrivate.into());
                }
                let kma = Kma::open(&dir)?;
                with_size!(
                    kma.bits(),
                    revoke_sized,
                    (&kma, &user, &public, private.as_deref())
                )?;
                if public_only {
                    eprintln!(
                        "warning: the private cloud still holds {user:?}'s opacity key; revoke \
                         there too with --private"
                    );
                }
                println!("user {user:?} revoked");
            }
        },
        Cmd::Pack(a) => {
            let user = UserDir::new(&a.keys);
            output(
                &a.out,
                force,
                &[
                    (&user.keys_path(), "user's key file"),
                    (&user.params_path(), "params file"),
                ],
            )?;
            if let Some(input) = &a.input.input {
                output(&a.out, force, &[(input, "input volume")])?;
            }
            with_size!(user.bits()?, pack_sized, (&a, &progress))?;
            println!("packed {}", a.out.display());
        }
        Cmd::Store {
            public,
            volume,
            allow,
            replace,
            file,
        } => {
            let stored = with_size!(
                volume_file_bits(&file)?,
                store_sized,
                (&public, &volume, &file, &allow, replace, &progress)
            )?;
            println!(
                "{} {}; may render: {}",
                if stored.replaced {
                    "replaced"
                } else {
                    "stored"
                },
                stored.path.display(),
                policy_line(&stored.policy)
            );
        }
        Cmd::Policy {
            public,
            volume,
            allow,
            deny,
        } => {
            let p = PublicCloudDir::new(&public).set_policy(&volume, &allow, &deny)?;
            println!("volume {volume:?} may be rendered by: {}", policy_line(&p));
        }
        Cmd::Request(a) => {
            if a.view.extent.len() != 3 {
                bail!("--extent needs three numbers: x,y,z");
            }
            let user = UserDir::new(&a.keys);
            let keys = [
                (user.keys_path(), "user's key file"),
                (user.params_path(), "params file"),
            ];
            let mut inputs: Vec<(&Path, &'static str)> =
                keys.iter().map(|(p, w)| (p.as_path(), *w)).collect();
            output(&a.out, force, &inputs)?;
            inputs.push((&a.out, "request output"));
            output(&a.pending, force, &inputs)?;
            if fsio::same_path(&a.out, &a.pending) {
                bail!("--out and --pending name the same file; give two paths");
            }
            a.view.view().validate()?;
            with_size!(user.bits()?, request_sized, (&a))?;
            println!("request written to {}", a.out.display());
        }
        Cmd::Render {
            public,
            volume,
            request,
            out,
        } => {
            let cloud = PublicCloudDir::new(&public);
            let stored = cloud.volume_path(&volume)?;
            output(
                &out,
                force,
                &[(&request, "request"), (&stored, "stored volume")],
            )?;
            let bits = cloud.volume_bits(&volume)?;
            let request = read(
                &request,
                "request",
                crypt3d_render::messages::MAX_REQUEST_BYTES as u64,
            )?;
            let bar = progress.bar(0, "rendering rays");
            with_size!(
                bits,
                render_sized,
                (&public, &volume, &request, &out, |d, t| {
                    bar.set_length(t);
                    bar.set_position(d);
                })
            )?;
            bar.finish_and_clear();
            println!("partial render written to {}", out.display());
        }
        Cmd::Finish {
            private,
            input,
            out,
            pixels_out,
        } => {
            output(&out, force, &[(&input, "partial render")])?;
            if let Some(p) = &pixels_out {
                output(
                    p,
                    force,
                    &[(&input, "partial render"), (&out, "image output")],
                )?;
                if fsio::same_path(p, &out) {
                    bail!("--out and --pixels-out name the same file; give two paths");
                }
            }
            let bar = progress.bar(0, "compositing rays");
            let done = with_size!(
                message_bits(&input)?,
                finish_sized,
                (&private, &input, pixels_out.as_deref(), |d, t| {
                    bar.set_length(t);
                    bar.set_position(d);
                })
            )?;
            bar.finish_and_clear();
            fsio::write_atomic(&out, &done.image)?;
            println!("encrypted image written to {}", out.display());
            match (done.pixels, pixels_out) {
                (Some(p), Some(path)) => {
                    fsio::write_atomic(&path, &p)?;
                    println!(
                        "pixels for the public cloud's pre-decryption written to {}",
                        path.display()
                    );
                }
                (None, Some(_)) => {
                    println!("(the colour was pre-decrypted per sample: no pixels to write)")
                }
                _ => {}
            }
        }
        Cmd::Predecrypt { public, input, out } => {
            output(&out, force, &[(&input, "pixels")])?;
            let pixels = read(&input, "pixels", MAX_MESSAGE)?;
            let bits = crypt3d_render::messages::peek_modulus_bits(&pixels)
                .map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
            let sp = progress.spinner("pre-decrypting pixels");
            with_size!(bits, predecrypt_sized, (&public, &pixels, &out))?;
            sp.finish_and_clear();
            println!("pre-decrypted pixels written to {}", out.display());
        }
        Cmd::Decrypt {
            keys,
            pending,
            input,
            pixels,
            out,
        } => {
            let user = UserDir::new(&keys);
            let mut inputs: Vec<(&Path, &'static str)> =
                vec![(&pending, "pending request"), (&input, "encrypted image")];
            let key_files = [user.keys_path(), user.params_path()];
            inputs.push((&key_files[0], "user's key file"));
            inputs.push((&key_files[1], "params file"));
            if let Some(p) = &pixels {
                inputs.push((p, "pre-decrypted pixels"));
            }
            output(&out, force, &inputs)?;
            with_size!(
                user.bits()?,
                decrypt_sized,
                (&keys, &pending, &input, pixels.as_deref(), &out)
            )?;
            println!("image written to {}", out.display());
        }
        Cmd::Verify { file } => {
            inspect::verify(&file, &progress)?;
            println!("{}: valid", file.display());
        }
        Cmd::Inspect { file } => print!("{}", inspect::inspect(&file)?),
        Cmd::Demo(a) => crate::demo::run(&a, &progress)?,
        Cmd::Bench(a) => crate::bench::run(&a, &progress)?,
        Cmd::Attack {
            file,
            out,
            known_voxel,
            known_rgba,
        } => {
            let (Ok(kv), Ok(rgba)) = (
                <[u64; 3]>::try_from(known_voxel),
                <[u8; 4]>::try_from(known_rgba),
            ) else {
                bail!("--known-voxel needs x,y,z and --known-rgba needs r,g,b,a");
            };
            output(&out, force, &[(&file, "volume file")])?;
            let m = Mapped::open(&file)?;
            let view =
                crypt3d_format::VolumeView::parse(m.bytes(), &crypt3d_format::Limits::DEFAULT)
                    .with_context(|| format!("reading {}", file.display()))?;
            let idx = view.geometry().index(kv[0], kv[1], kv[2])?;
            let sp = progress.spinner("recovering V' from ciphertext quotients");
            let raw = match view.header().modulus_bits {
                1024 => crypt3d_render::attack::recover_shared::<16, 32>(&view, idx, rgba),
                2048 => crypt3d_render::attack::recover_shared::<32, 64>(&view, idx, rgba),
                _ => crypt3d_render::attack::recover_shared::<48, 96>(&view, idx, rgba),
            }
            .map_err(|e| anyhow::anyhow!("attack failed on {}: {e}", file.display()))?;
            sp.finish_and_clear();
            fsio::write_atomic(&out, &raw)?;
            println!(
                "recovered {} voxels of V' into {}",
                raw.len() / 4,
                out.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
