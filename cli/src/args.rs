//! The command line: every subcommand's arguments (clap). Parsing only;
//! `verbs`, `demo` and `bench` run them.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use crypt3d_format::Layout;
use crypt3d_protocol::outsourcer::{Looks, Source};
use crypt3d_render::{NamedView, Orientation, Shading, View, messages::ColourPredecryption};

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

/// Exponent-length profile of the KMA's keys (SECURITY.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ValueEnum)]
pub enum ProfileArg {
    /// |n|-bit secrets and randomness: no assumption beyond BCP's.
    #[default]
    Full,
    /// |n|/2-bit secrets and randomness (Damgård–Jurik–Nielsen).
    Half,
    /// 2κ-bit secrets and randomness (short-exponent DDH, an assumption).
    Short,
}

impl From<ProfileArg> for crypt3d_core::Profile {
    fn from(p: ProfileArg) -> Self {
        match p {
            ProfileArg::Full => crypt3d_core::Profile::Full,
            ProfileArg::Half => crypt3d_core::Profile::Half,
            ProfileArg::Short => crypt3d_core::Profile::Short,
        }
    }
}

/// How a volume reaches the public cloud's store.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ValueEnum)]
pub enum IngestArg {
    /// Encrypted under the owner's keys, re-encrypted by the public cloud (the paper's).
    #[default]
    TwoStage,
    /// Encrypted under the master public keys by a trusted outsourcer; the public cloud validates.
    Direct,
}

impl IngestArg {
    /// The name `bench --json` reports.
    pub fn name(self) -> &'static str {
        match self {
            IngestArg::TwoStage => "two-stage",
            IngestArg::Direct => "direct",
        }
    }
}

/// How the private cloud decrypts opacity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum OpacityDecryptionArg {
    /// By CRT with the opacity instance's factors, from e2 alone (what a KMA gives it since trapdoors are kept).
    #[default]
    Trapdoor,
    /// With the opacity master secret, from (e1, e2) (a KMA initialised before trapdoors were kept).
    Key,
}

impl OpacityDecryptionArg {
    /// The name `bench --json` reports.
    pub fn name(self) -> &'static str {
        match self {
            OpacityDecryptionArg::Trapdoor => "trapdoor",
            OpacityDecryptionArg::Key => "key",
        }
    }
}

/// Where the public cloud pre-decrypts the colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PredecryptionArg {
    /// Every colour sample, during rendering (the 3DCrypt paper's pipeline).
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
        /// The public cloud's directory, or its server's URL
        /// (https://HOST:PORT; then --keys is the owner's key directory).
        #[arg(long)]
        public: PathBuf,
        /// With a URL: the volume owner's key directory.
        #[arg(long)]
        keys: Option<PathBuf>,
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
        /// Refuse a request of more samples than this (all rays together;
        /// the paper's 256² view of a 256³ volume takes 3.4 M). The work is
        /// printed, with a time measured on this machine, before it starts.
        #[arg(long, default_value_t = DEFAULT_MAX_SAMPLES,
              value_parser = clap::value_parser!(u64).range(1..))]
        max_samples: u64,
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
        /// What the image is composited over: black (default), white, R,G,B
        /// or #rrggbb (an opaque RGB PNG), or none (straight-alpha RGBA).
        #[arg(long, default_value = "black", value_parser = parse_background)]
        background: Background,
    },
    /// Run a cloud as a network server (HTTPS with client certificates).
    Serve {
        #[command(subcommand)]
        cmd: ServeCmd,
    },
    /// Run a worker of a cloud's scale-out: take tasks from its queue,
    /// compute them, store the pieces (services/SCALE-OUT.md).
    Worker {
        #[command(subcommand)]
        cmd: WorkerCmd,
    },
    /// Outsourcer: upload a packed volume to the public cloud's server.
    Upload {
        /// The user's key directory (keys and TLS identity).
        #[arg(long)]
        keys: PathBuf,
        /// The public cloud's URL (https://HOST:PORT).
        #[arg(long)]
        public: String,
        /// Name to store the volume under.
        #[arg(long)]
        name: String,
        /// Users (besides the owner) allowed to render it.
        #[arg(long)]
        allow: Vec<String>,
        /// Replace a stored volume of that name (same owner only).
        #[arg(long)]
        replace: bool,
        /// The packed volume file.
        file: PathBuf,
    },
    /// Image user: list the volumes one may render, with their dimensions.
    Volumes {
        /// The user's key directory (keys and TLS identity).
        #[arg(long)]
        keys: PathBuf,
        /// The public cloud's URL (https://HOST:PORT).
        #[arg(long)]
        public: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Image user: render a view of a stored volume through both servers
    /// and decrypt it into a PNG, in one command.
    View(NetViewArgs),
    /// Measure the servers under N concurrent image users on loopback:
    /// throughput, latency percentiles, peak memory, every image checked.
    Load(LoadArgs),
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
    Demo(DemoArgs),
    /// Outsourcer: render the classified volume in plaintext, locally (the
    /// float reference: no keys, no encryption), to choose a transfer
    /// function and view before packing.
    Preview(PreviewArgs),
    /// Measure every party's cost per item, next to the paper's numbers.
    Bench(BenchArgs),
    /// Recover V' from a shared-e1 volume file alone (the layout's leak, demonstrated).
    Attack {
        /// The volume file (as the public cloud stores it, or as packed).
        file: PathBuf,
        /// Where to write V' as raw RGBA u8, x fastest.
        #[arg(long)]
        out: PathBuf,
        /// A voxel whose plaintext is known, `X Y Z` or `X,Y,Z` (default:
        /// the corner, usually air).
        #[arg(long, num_args = 1..=3, value_delimiter = ',', default_values_t = [0u64, 0, 0])]
        known_voxel: Vec<u64>,
        /// Its RGBA, `R G B A` or `R,G,B,A` (default transparent black).
        #[arg(long, num_args = 1..=4, value_delimiter = ',', default_values_t = [0u8, 0, 0, 0])]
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
        /// Bits of n. A deployment's default is 2048 (112-bit security, as
        /// NIST SP 800-57 asks of new keys); 1024 is the paper's size and the
        /// demo's and bench's default (about 7× faster per exponentiation),
        /// for trials only.
        #[arg(long, default_value_t = 2048, value_parser = parse_bits)]
        modulus_bits: u32,
        /// Plain primes instead of safe primes (faster, for tests).
        #[arg(long)]
        plain_primes: bool,
        /// Exponent-length profile of every key (recorded in each).
        #[arg(long, value_enum, default_value_t = ProfileArg::Full)]
        profile: ProfileArg,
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
        /// The public cloud's directory (server-side keys), or its
        /// server's URL (https://HOST:PORT: the keys are sent over TLS and
        /// the user gets a certificate too).
        #[arg(long)]
        public: PathBuf,
        /// The private cloud's directory or URL (the user's opacity key, for image users).
        #[arg(long)]
        private: Option<PathBuf>,
        /// Enrol again an id that was revoked, for a new holder: new keys,
        /// none of the old holder's grants, the old holder's requests
        /// refused; recorded in the KMA's enrolments.log. Refused for an id
        /// never revoked.
        #[arg(long)]
        reenrol: bool,
    },
    /// Issue a cloud server's TLS identity (the KMA is the deployment's
    /// certificate authority).
    Server {
        /// Which cloud.
        #[arg(value_enum)]
        role: ServerRole,
        /// The KMA's directory.
        #[arg(long)]
        dir: PathBuf,
        /// The server's directory (its identity goes to DIR/tls/).
        #[arg(long)]
        out: PathBuf,
        /// Names and addresses clients reach it at.
        #[arg(long = "host", default_values_t = ["127.0.0.1".to_string(), "localhost".to_string()])]
        hosts: Vec<String>,
    },
    /// Make a trusted outsourcer: it gets the master public keys and writes
    /// volumes the public cloud stores without re-encrypting (SECURITY.md:
    /// a write capability that only a new KMA revokes).
    AddWriter {
        /// The KMA's directory.
        #[arg(long)]
        dir: PathBuf,
        /// The writer's id (the owner its volumes name).
        #[arg(long)]
        writer: String,
        /// Where the writer's keys go (and, with a URL, its TLS identity).
        #[arg(long)]
        writer_dir: PathBuf,
        /// The public cloud's directory (its list of trusted writers), or
        /// its `https://` URL.
        #[arg(long)]
        public: PathBuf,
    },
    /// Remove a trusted writer from the public cloud's list.
    RevokeWriter {
        /// The KMA's directory.
        #[arg(long)]
        dir: PathBuf,
        /// The writer's id.
        #[arg(long)]
        writer: String,
        /// The public cloud's directory, or its `https://` URL.
        #[arg(long)]
        public: PathBuf,
    },
    /// Revoke a user: delete their server-side keys (nothing is re-encrypted).
    Revoke {
        /// The KMA's directory.
        #[arg(long)]
        dir: PathBuf,
        /// The user's id.
        #[arg(long)]
        user: String,
        /// The public cloud's directory or server URL.
        #[arg(long)]
        public: PathBuf,
        /// The private cloud's directory or URL (its copy of the user's opacity key
        /// is deleted too).
        #[arg(long)]
        private: Option<PathBuf>,
        /// Revoke at the public cloud only, leaving the opacity key at the
        /// private cloud.
        #[arg(long, conflicts_with = "private")]
        public_only: bool,
    },
}

/// A cloud server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ServerRole {
    /// The public cloud.
    Public,
    /// The private cloud.
    Private,
}

/// `serve` subcommands.
#[derive(Debug, Subcommand)]
pub enum ServeCmd {
    /// The public cloud: Key, Policy and Volume Store; renders; pre-decrypts pixels.
    #[command(args_override_self = true)]
    Public {
        #[command(flatten)]
        common: ServeArgs,
    },
    /// The private cloud: finishes renders, hands each image to its user.
    #[command(args_override_self = true)]
    Private {
        #[command(flatten)]
        common: ServeArgs,
        /// The public cloud's URL (https://HOST:PORT).
        #[arg(long)]
        public: String,
        #[command(flatten)]
        viewer: ViewerArgs,
    },
}

/// The browser viewer's listener at the private cloud.
#[derive(Debug, Clone, Args)]
pub struct ViewerArgs {
    /// Also serve the browser viewer on this address (HTTPS with the
    /// private cloud's certificate, no client certificate: the page signs
    /// its requests).
    #[arg(long)]
    pub viewer_listen: Option<String>,
    /// The built page (default: `viewer/web` of this source tree, built by
    /// scripts/build-viewer.sh).
    #[arg(long)]
    pub viewer_assets: Option<PathBuf>,
    /// Where to write the viewer's URL once it accepts connections.
    #[arg(long)]
    pub viewer_ready_file: Option<PathBuf>,
}

/// What both servers take.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// A TOML file of these settings (each key a flag's name, e.g.
    /// `max-connections = 64`); the flags given here override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The server's directory (TLS identity from `kma server`, database,
    /// volumes or images).
    #[arg(long)]
    pub dir: PathBuf,
    /// Address to listen on; port 0 picks a free one.
    #[arg(long, default_value = "127.0.0.1:0")]
    pub listen: String,
    /// Database URL: sqlite:PATH (default DIR/cloud.db) or postgres://…
    #[arg(long)]
    pub db: Option<String>,
    /// Once it accepts connections, write its base URL here.
    #[arg(long)]
    pub ready_file: Option<PathBuf>,
    /// Render jobs run at once.
    #[arg(long, default_value_t = 2)]
    pub concurrent_jobs: usize,
    /// Jobs one user may have in progress.
    #[arg(long, default_value_t = 4)]
    pub jobs_per_user: usize,
    /// Jobs in progress in all.
    #[arg(long, default_value_t = 64)]
    pub max_queued: usize,
    /// Connections served at once (each listener); the next is answered
    /// 503.
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u32).range(1..))]
    pub max_connections: u32,
    /// Largest upload, in MiB.
    #[arg(long, default_value_t = 65536)]
    pub max_upload_mib: u64,
    /// Seconds a client has for its TLS handshake and each request head.
    #[arg(long, default_value_t = 10.0)]
    pub handshake_timeout_s: f64,
    /// Seconds a request body may stall before the request is dropped.
    #[arg(long, default_value_t = 30.0)]
    pub idle_timeout_s: f64,
    /// Seconds the private cloud may go without word on a job it claimed
    /// before the public cloud fails the job (the private cloud renews it
    /// four times per lease while it works).
    #[arg(long, default_value_t = 300.0)]
    pub lease_s: f64,
    /// Seconds an ended job's results (image, pixels) are kept before
    /// they are deleted (the job then reads "expired").
    #[arg(long, default_value_t = 86_400.0)]
    pub retain_s: f64,
    /// Log as JSON lines instead of text.
    #[arg(long)]
    pub log_json: bool,
    /// Serve Prometheus metrics (`GET /metrics`, plain HTTP) on this
    /// address: bind it to loopback or the monitoring network.
    #[arg(long)]
    pub metrics_listen: Option<String>,
    /// Where to write the metrics' URL once they are served.
    #[arg(long, requires = "metrics_listen")]
    pub metrics_ready_file: Option<PathBuf>,
    #[command(flatten)]
    pub scale: ScaleArgs,
}

/// Scale-out: a cloud's queue and object store (services/SCALE-OUT.md).
#[derive(Debug, Clone, Args)]
pub struct ScaleArgs {
    /// Render on workers: the cloud's NATS JetStream servers
    /// (nats://HOST:PORT, comma-separated). Without it the server renders
    /// itself.
    #[arg(long, value_delimiter = ',')]
    pub queue: Vec<String>,
    /// The cloud's object store: s3://BUCKET[/PREFIX] (the AWS_*
    /// variables give the endpoint and credentials) or a directory
    /// (default: the server's directory).
    #[arg(long)]
    pub store: Option<String>,
    /// The queue's name (its stream; default crypt3d_public or
    /// crypt3d_private).
    #[arg(long)]
    pub queue_name: Option<String>,
    /// Rays per task.
    #[arg(long, default_value_t = 1024, value_parser = clap::value_parser!(u64).range(1..))]
    pub rays_per_task: u64,
    /// Seconds a job may go without any of its tasks finishing before it
    /// fails (its workers are gone, or too slow for the lease).
    #[arg(long, default_value_t = 300.0)]
    pub task_lease_s: f64,
    /// Seconds a task may go without word from its worker before it is
    /// delivered again (workers report every third of it).
    #[arg(long, default_value_t = 30.0)]
    pub ack_wait_s: f64,
    /// Deliveries of one task at most; the last failing fails its job.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(i64).range(1..))]
    pub max_deliver: i64,
}

/// `worker` subcommands.
#[derive(Debug, Subcommand)]
pub enum WorkerCmd {
    /// Renders the public cloud's tasks (ray casting on ciphertexts).
    Public {
        /// The public cloud's directory, or a copy of its seal key's
        /// file: the worker opens the requests' permutation seeds.
        #[arg(long)]
        dir: PathBuf,
        /// Where fetched volumes are kept (default DIR/worker-cache).
        #[arg(long)]
        cache: Option<PathBuf>,
        /// Their bound, in MiB.
        #[arg(long, default_value_t = 16384)]
        cache_mib: u64,
        #[command(flatten)]
        common: WorkerArgs,
    },
    /// Composites the private cloud's tasks.
    Private {
        #[command(flatten)]
        common: WorkerArgs,
    },
}

/// What both workers take.
#[derive(Debug, Args)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub scale: ScaleArgs,
    /// Threads it computes with (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Stop after this many tasks.
    #[arg(long)]
    pub max_tasks: Option<u64>,
    /// Log as JSON lines instead of text.
    #[arg(long)]
    pub log_json: bool,
}

/// `load` arguments.
#[derive(Debug, Args)]
pub struct LoadArgs {
    /// Concurrent image users, one run per value (`1,4,16`).
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 4, 16])]
    pub users: Vec<usize>,
    /// Renders each user asks for, one after the other.
    #[arg(long, default_value_t = 4)]
    pub renders: usize,
    /// Phantom size (voxels per side).
    #[arg(long, default_value_t = 16)]
    pub size: usize,
    /// Image size (pixels per side).
    #[arg(long, default_value_t = 16)]
    pub image: u32,
    /// Randomness layout of the volume rendered.
    #[arg(long, value_enum, default_value_t = LayoutArg::PerVoxel)]
    pub layout: LayoutArg,
    /// Bits of n.
    #[arg(long, default_value_t = 1024, value_parser = parse_bits)]
    pub modulus_bits: u32,
    /// Render jobs each server runs at once.
    #[arg(long, default_value_t = 2)]
    pub concurrent_jobs: usize,
    /// The public cloud's database URL (default SQLite in its directory).
    #[arg(long)]
    pub db: Option<String>,
    /// Where the deployment is made (default a fresh temporary directory).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one JSON line per run.
    #[arg(long)]
    pub json: bool,
}

/// `view` arguments.
#[derive(Debug, Args)]
pub struct NetViewArgs {
    /// The user's key directory (keys and TLS identity).
    #[arg(long)]
    pub keys: PathBuf,
    /// The public cloud's URL.
    #[arg(long)]
    pub public: String,
    /// The private cloud's URL.
    #[arg(long)]
    pub private: String,
    /// The stored volume.
    #[arg(long, required_unless_present = "job")]
    pub volume: Option<String>,
    /// Pick up job ID again instead of asking a new render: the job `view`
    /// printed when it was accepted, after a lost connection or a restart
    /// (its request is kept in the key directory until its image is
    /// fetched).
    #[arg(long, conflicts_with = "volume")]
    pub job: Option<String>,
    #[command(flatten)]
    pub view: ViewArgs,
    /// Where the colour is pre-decrypted (default: per pixel for per-voxel
    /// volumes, per sample for shared ones).
    #[arg(long, value_enum)]
    pub colour_predecryption: Option<PredecryptionArg>,
    /// What the image is composited over: black (default), white, R,G,B
    /// or #rrggbb (an opaque RGB PNG), or none (straight-alpha RGBA).
    #[arg(long, default_value = "black", value_parser = parse_background)]
    pub background: Background,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Where a volume comes from.
#[derive(Debug, Args)]
pub struct InputArgs {
    /// A volume file: .nii, .nii.gz, .nrrd, .nhdr, .dcm or a DICOM series
    /// directory, or raw with a `FILE.json` sidecar.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Use the built-in Shepp–Logan phantom of this size instead.
    #[arg(long, conflicts_with = "head")]
    pub phantom: Option<usize>,
    /// Use the built-in CT-like head phantom (HU: skin, skull, brain,
    /// ventricles, eyes) of this size instead.
    #[arg(long)]
    pub head: Option<usize>,
    #[command(flatten)]
    pub looks: LooksArgs,
}

/// How the volume is classified and shaded before encryption.
#[derive(Debug, Clone, Args)]
pub struct LooksArgs {
    /// Transfer function: a preset (phantom, ct-skin, ct-bone, ct-soft,
    /// mri-head, mri-brain) or a file (README: transfer functions).
    #[arg(long)]
    pub tf: Option<String>,
    /// No shading.
    #[arg(long)]
    pub no_shading: bool,
    /// Ambient shading term, 0 to 1.
    #[arg(long, default_value_t = Shading::default().ambient, allow_hyphen_values = true,
          value_parser = number_in_f32(0.0, 1.0))]
    pub ambient: f32,
    /// Diffuse shading term, 0 to 1.
    #[arg(long, default_value_t = Shading::default().diffuse, allow_hyphen_values = true,
          value_parser = number_in_f32(0.0, 1.0))]
    pub diffuse: f32,
    /// Specular shading term, 0 to 1 (a highlight as seen from the light).
    #[arg(long, default_value_t = Shading::default().specular, allow_hyphen_values = true,
          value_parser = number_in_f32(0.0, 1.0))]
    pub specular: f32,
    /// Specular exponent, 1 to 1000.
    #[arg(long, default_value_t = Shading::default().shininess, allow_hyphen_values = true,
          value_parser = number_in_f32(1.0, 1000.0))]
    pub shininess: f32,
    /// Direction towards the light in patient space, `L,P,S`
    /// (+x the patient's left, +y posterior, +z superior; default
    /// 0.4,-0.75,0.5: in front, above, to the left).
    #[arg(long, num_args = 1, value_delimiter = ',', allow_hyphen_values = true)]
    pub light: Vec<f32>,
    /// Crop the volume to the box of its visible voxels before encrypting
    /// (smaller file, faster renders; the box becomes public: SECURITY.md).
    #[arg(long)]
    pub crop: bool,
}

impl Default for LooksArgs {
    fn default() -> Self {
        let s = Shading::default();
        Self {
            tf: None,
            no_shading: false,
            ambient: s.ambient,
            diffuse: s.diffuse,
            specular: s.specular,
            shininess: s.shininess,
            light: Vec::new(),
            crop: false,
        }
    }
}

impl LooksArgs {
    /// The transfer function, shading and crop asked for.
    pub fn looks(&self) -> anyhow::Result<Looks> {
        let light = match self.light.as_slice() {
            [] => Shading::default().light,
            [x, y, z] => [*x, *y, *z],
            other => anyhow::bail!("--light needs three values, L,P,S (got {})", other.len()),
        };
        Ok(Looks {
            transfer_function: self.tf.clone(),
            no_shading: self.no_shading,
            shading: Some(Shading {
                ambient: self.ambient,
                diffuse: self.diffuse,
                specular: self.specular,
                shininess: self.shininess,
                light,
                ..Shading::default()
            }),
            crop: self.crop,
        })
    }
}

impl InputArgs {
    /// Where the volume comes from (the phantom of `--phantom` or 32³ by
    /// default).
    pub fn source(&self) -> anyhow::Result<Source> {
        match (&self.input, self.phantom, self.head) {
            (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
                anyhow::bail!("give either --input or a phantom, not both")
            }
            (Some(p), None, None) => Ok(Source::File(p.clone())),
            (None, _, Some(n)) => Ok(Source::Head(n)),
            (None, n, None) => Ok(Source::Phantom(n.unwrap_or(32))),
        }
    }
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
    /// Encrypt under the master public keys of a trusted writer's
    /// `writer.3dk` (kma add-writer): the public cloud then stores the file
    /// without re-encrypting it.
    #[arg(long)]
    pub direct: bool,
    /// The encrypted volume file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// A named view of the patient (LPS patient space, from the input's
/// orientation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NamedViewArg {
    /// From the front, superior up, the patient's left on the image's right.
    Anterior,
    /// From behind, superior up.
    Posterior,
    /// From the patient's left side, superior up.
    Left,
    /// From the patient's right side, superior up.
    Right,
    /// From above the head, anterior up.
    Superior,
    /// From below, anterior up (the radiological axial convention).
    Inferior,
}

impl From<NamedViewArg> for NamedView {
    fn from(v: NamedViewArg) -> Self {
        match v {
            NamedViewArg::Anterior => NamedView::Anterior,
            NamedViewArg::Posterior => NamedView::Posterior,
            NamedViewArg::Left => NamedView::Left,
            NamedViewArg::Right => NamedView::Right,
            NamedViewArg::Superior => NamedView::Superior,
            NamedViewArg::Inferior => NamedView::Inferior,
        }
    }
}

/// Where the camera is: a named view, turned and raised from it.
#[derive(Debug, Clone, Args)]
pub struct CameraArgs {
    /// The named view the camera starts from.
    #[arg(long = "view", value_enum, default_value_t = NamedViewArg::Anterior)]
    pub named: NamedViewArg,
    /// Degrees the camera turns about the view's up axis (positive: towards
    /// the image's right).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true,
          value_parser = number_in(-360.0, 360.0, Ends::Closed))]
    pub azimuth: f64,
    /// Degrees the camera rises towards the view's up direction.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true,
          value_parser = number_in(-90.0, 90.0, Ends::Open))]
    pub elevation: f64,
    /// Camera distance from the centre, in volume diagonals (default: the
    /// nearest that keeps the whole volume in the image).
    #[arg(long, allow_hyphen_values = true, value_parser = number_in(0.0, 1000.0, Ends::OpenClosed))]
    pub distance: Option<f64>,
    /// Vertical field of view (degrees); ignored with --ortho.
    #[arg(long, default_value_t = crypt3d_render::DEFAULT_FOV_DEGREES,
          allow_hyphen_values = true, value_parser = number_in(0.1, 179.0, Ends::Open))]
    pub fov: f64,
    /// Orthographic projection with this view height (world units, mm for
    /// most inputs).
    #[arg(long, allow_hyphen_values = true, value_parser = number_in(0.0, 1e9, Ends::Open))]
    pub ortho: Option<f64>,
    /// Sampling step along rays, in voxels (0.01 to 1000).
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true,
          value_parser = number_in(0.01, 1000.0, Ends::Closed))]
    pub step: f64,
}

impl CameraArgs {
    /// The view of a `width`×`height` image of a volume of physical size
    /// `extent` (along its index axes) turned by `orientation`.
    pub fn view(
        &self,
        extent: [f64; 3],
        orientation: &Orientation,
        width: u32,
        height: u32,
    ) -> View {
        self.spec(width, height).view(extent, orientation)
    }

    /// The choice as render-core takes it.
    pub fn spec(&self, width: u32, height: u32) -> crypt3d_render::ViewSpec {
        crypt3d_render::ViewSpec {
            named: self.named.into(),
            azimuth: self.azimuth,
            elevation: self.elevation,
            distance: self.distance,
            fov: self.fov,
            ortho: self.ortho,
            step: self.step,
            width,
            height,
        }
    }
}

/// The view of a request.
#[derive(Debug, Clone, Args)]
pub struct ViewArgs {
    /// Image width (1 to 8192; with the height, at most 2048² pixels).
    #[arg(long, default_value_t = 256,
          value_parser = clap::value_parser!(u32).range(1..=i64::from(crypt3d_render::MAX_IMAGE_SIDE)))]
    pub width: u32,
    /// Image height (1 to 8192).
    #[arg(long, default_value_t = 256,
          value_parser = clap::value_parser!(u32).range(1..=i64::from(crypt3d_render::MAX_IMAGE_SIDE)))]
    pub height: u32,
    #[command(flatten)]
    pub camera: CameraArgs,
    /// The volume's physical size, `X Y Z` or `X,Y,Z`, to frame the view
    /// (default: the stored volume's own, from its header).
    #[arg(long, num_args = 1..=3, value_delimiter = ',')]
    pub extent: Vec<f64>,
}

impl ViewArgs {
    /// The view, framing `extent` (turned by `orientation`) unless
    /// `--extent` was given.
    pub fn view_framing(
        &self,
        extent: [f64; 3],
        orientation: &Orientation,
    ) -> anyhow::Result<View> {
        let given = if self.extent.is_empty() {
            extent.to_vec()
        } else {
            self.extent.clone()
        };
        let Ok(e) = <[f64; 3]>::try_from(given.as_slice()) else {
            anyhow::bail!(
                "--extent needs three values, X Y Z or X,Y,Z (got {})",
                given.len()
            );
        };
        Ok(self.camera.view(e, orientation, self.width, self.height))
    }

    /// Refuses an image larger than every party renders (2048² pixels,
    /// [`crypt3d_render::RenderLimits::DEFAULT`]), before a request is made.
    pub fn check_pixels(&self) -> anyhow::Result<()> {
        crypt3d_render::RenderLimits::DEFAULT
            .check_pixels(u64::from(self.width) * u64::from(self.height))
            .map_err(|e| anyhow::anyhow!("--width × --height: {e}"))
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
    /// A copy of the volume file to frame the view from (only its public
    /// header is read: dimensions and spacing). Give it or --extent.
    #[arg(long, conflicts_with = "extent")]
    pub volume: Option<PathBuf>,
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

/// The default `--max-samples` of `render` and `demo`: 2²⁵, room for a
/// 256² view of a 256³ volume at step 1 (about 20 M samples).
pub const DEFAULT_MAX_SAMPLES: u64 = 1 << 25;

/// Which ends of a range [`number_in`] accepts.
#[derive(Debug, Clone, Copy)]
pub enum Ends {
    /// Both.
    Closed,
    /// Neither.
    Open,
    /// The upper only.
    OpenClosed,
}

/// A parser of a finite number within `lo`–`hi`: a view's or a shading's
/// value is refused as the command line is read, before any work, rather
/// than by the renderer after the steps before it.
pub fn number_in(
    lo: f64,
    hi: f64,
    ends: Ends,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        let v: f64 = s
            .trim()
            .parse()
            .map_err(|_| format!("{s:?} is not a number"))?;
        let ok = v.is_finite()
            && match ends {
                Ends::Closed => (lo..=hi).contains(&v),
                Ends::Open => v > lo && v < hi,
                Ends::OpenClosed => v > lo && v <= hi,
            };
        if ok {
            Ok(v)
        } else {
            let (a, b) = match ends {
                Ends::Closed => ("", ""),
                Ends::Open => (" (exclusive)", " (exclusive)"),
                Ends::OpenClosed => (" (exclusive)", ""),
            };
            Err(format!("must be between {lo}{a} and {hi}{b}"))
        }
    }
}

/// [`number_in`] for a shading term (both ends included).
pub fn number_in_f32(
    lo: f32,
    hi: f32,
) -> impl Fn(&str) -> Result<f32, String> + Clone + Send + Sync + 'static {
    let f = number_in(f64::from(lo), f64::from(hi), Ends::Closed);
    move |s: &str| f(s).map(|v| v as f32)
}

/// Parses a modulus size: 1024, 2048 or 3072.
pub fn parse_bits(s: &str) -> Result<u32, String> {
    match s {
        "1024" => Ok(1024),
        "2048" => Ok(2048),
        "3072" => Ok(3072),
        _ => Err("must be 1024, 2048 or 3072".into()),
    }
}

/// What a rendered image is composited over, and so how its PNG is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Background {
    /// An opaque colour: the PNG is RGB, the picture as composited.
    Opaque([u8; 3]),
    /// Nothing: the PNG is straight-alpha RGBA (composited over black,
    /// then divided by the coverage).
    Transparent,
}

impl Background {
    /// The colour the renderer composites over (black when transparent:
    /// associated colour).
    pub fn colour(self) -> [u8; 3] {
        match self {
            Background::Opaque(c) => c,
            Background::Transparent => [0, 0, 0],
        }
    }
}

/// `black`, `white`, `none` (transparent), `R,G,B` (0–255 each) or
/// `#rrggbb`.
pub fn parse_background(s: &str) -> Result<Background, String> {
    const HELP: &str = "must be black, white, none, R,G,B (each 0-255) or #rrggbb";
    let t = s.trim().to_ascii_lowercase();
    match t.as_str() {
        "black" => return Ok(Background::Opaque([0, 0, 0])),
        "white" => return Ok(Background::Opaque([255, 255, 255])),
        "none" | "transparent" => return Ok(Background::Transparent),
        _ => {}
    }
    if let Some(hex) = t.strip_prefix('#') {
        if hex.len() != 6 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(HELP.into());
        }
        let c = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).map_err(|_| HELP.to_string());
        return Ok(Background::Opaque([c(0)?, c(2)?, c(4)?]));
    }
    let parts: Vec<&str> = t.split(',').map(str::trim).collect();
    match parts.as_slice() {
        [r, g, b] => {
            let c = |v: &str| v.parse::<u8>().map_err(|_| HELP.to_string());
            Ok(Background::Opaque([c(r)?, c(g)?, c(b)?]))
        }
        _ => Err(HELP.into()),
    }
}

/// `preview` arguments.
#[derive(Debug, Args)]
pub struct PreviewArgs {
    #[command(flatten)]
    pub input: InputArgs,
    #[command(flatten)]
    pub view: ViewArgs,
    /// What the image is composited over: black (default), white, R,G,B
    /// or #rrggbb (an opaque RGB PNG), or none (straight-alpha RGBA).
    #[arg(long, default_value = "black", value_parser = parse_background)]
    pub background: Background,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// `demo` arguments (this interface is fixed: scripts depend on it).
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Working directory for every party's files.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// A real volume instead of the phantom: .nii, .nii.gz, .nrrd, .nhdr, .dcm or a DICOM
    /// series directory, or raw with a `FILE.json` sidecar.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Phantom size (voxels per side).
    #[arg(long, default_value_t = 48)]
    pub size: usize,
    /// The Shepp–Logan phantom instead of the head phantom.
    #[arg(long, conflicts_with = "input")]
    pub shepp_logan: bool,
    /// Image size (pixels per side).
    #[arg(long, default_value_t = 64)]
    pub image: u32,
    /// Randomness layout.
    #[arg(long, value_enum, default_value_t = LayoutArg::Shared)]
    pub layout: LayoutArg,
    /// Bits of n: 1024 (the paper's size, fast) by default for a trial;
    /// `kma init` defaults to 2048 for deployments.
    #[arg(long, default_value_t = 1024, value_parser = parse_bits)]
    pub modulus_bits: u32,
    /// Exponent-length profile of the keys.
    #[arg(long, value_enum, default_value_t = ProfileArg::Full)]
    pub profile: ProfileArg,
    /// What the images are composited over: black (default), white, R,G,B
    /// or #rrggbb (opaque RGB PNGs), or none (straight-alpha RGBA).
    #[arg(long, default_value = "black", value_parser = parse_background)]
    pub background: Background,
    /// Run the flow through both servers (`serve public`, `serve private`)
    /// started on loopback as child processes, over HTTPS.
    #[arg(long)]
    pub services: bool,
    /// With --services: the public cloud's database URL (default its
    /// directory's SQLite file).
    #[arg(long, requires = "services")]
    pub db: Option<String>,
    /// With --services: also serve the browser viewer (at the private
    /// cloud), write OUT/viewer.json (the page's URL, bob's key file, the
    /// CLI's decryption of the page's default view, the command that
    /// revokes bob) and keep the deployment running until SIGTERM.
    #[arg(long, requires = "services")]
    pub viewer: bool,
    /// With --viewer: the built page (default: viewer/web of this source
    /// tree, built by scripts/build-viewer.sh).
    #[arg(long, requires = "viewer")]
    pub viewer_assets: Option<PathBuf>,
    /// With --services: render on N worker processes per cloud (`worker
    /// public`, `worker private`), through NATS JetStream and an object
    /// store (services/SCALE-OUT.md).
    #[arg(long, requires = "services", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=256))]
    pub workers: Option<usize>,
    /// With --workers: threads per worker (default: one per core).
    #[arg(long, requires = "workers")]
    pub worker_threads: Option<usize>,
    /// With --workers: a NATS server both clouds' queues use
    /// (nats://HOST:PORT, comma-separated for a cluster); default: one
    /// `nats-server` per cloud, started here.
    #[arg(long, requires = "workers", value_delimiter = ',')]
    pub queue: Vec<String>,
    /// With --workers: an S3 bucket for both clouds' objects
    /// (s3://BUCKET[/PREFIX]; each cloud under a prefix of its own);
    /// default: a directory of each cloud's.
    #[arg(long, requires = "workers")]
    pub store: Option<String>,
    /// With --workers: rays per task (default: about four tasks per
    /// worker, at least 64 rays).
    #[arg(long, requires = "workers")]
    pub rays_per_task: Option<u64>,
    #[command(flatten)]
    pub looks: LooksArgs,
    #[command(flatten)]
    pub camera: CameraArgs,
    /// Refuse a view of more samples than this (all rays together); the
    /// work is printed, with a time measured on this machine, first.
    #[arg(long, default_value_t = DEFAULT_MAX_SAMPLES,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_samples: u64,
}

impl DemoArgs {
    /// The volume the demo outsources: `--input`, else the chosen phantom.
    pub fn input_args(&self) -> InputArgs {
        let phantom = self.input.is_none();
        InputArgs {
            input: self.input.clone(),
            phantom: (phantom && self.shepp_logan).then_some(self.size),
            head: (phantom && !self.shepp_logan).then_some(self.size),
            looks: self.looks.clone(),
        }
    }
}

/// `bench` arguments (this interface is fixed: scripts depend on it).
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Bits of n.
    #[arg(long, default_value_t = 1024, value_parser = parse_bits)]
    pub modulus_bits: u32,
    /// Randomness layout.
    #[arg(long, value_enum, default_value_t = LayoutArg::Shared)]
    pub layout: LayoutArg,
    /// Where the colour is pre-decrypted (default: per pixel in the
    /// per-voxel layout, where it saves most of the public cloud's work;
    /// per sample in the shared one, the only choice there).
    #[arg(long, value_enum)]
    pub colour_predecryption: Option<PredecryptionArg>,
    /// Exponent-length profile of the keys.
    #[arg(long, value_enum, default_value_t = ProfileArg::Full)]
    pub profile: ProfileArg,
    /// How the volume is ingested (its encryption and the public cloud's step).
    #[arg(long, value_enum, default_value_t = IngestArg::TwoStage)]
    pub ingest: IngestArg,
    /// How the private cloud decrypts opacity.
    #[arg(long, value_enum, default_value_t = OpacityDecryptionArg::Trapdoor)]
    pub opacity_decryption: OpacityDecryptionArg,
    /// Print one JSON object as the last line of stdout.
    #[arg(long)]
    pub json: bool,
}
