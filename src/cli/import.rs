//! `import captures|range|mesh|calibration`: the sources, through the pipeline's imports.

use super::choices::{CodedAxis, MeshAs, Model, World};
use super::{reported, say};
use clap::{Args, Subcommand};
use rangebody::error::Result;
use rangebody::pipeline::import;
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum ImportCmd {
    /// A folder of one station and stage position's frames: 8- or 16-bit PNG, 8-bit JPEG or
    /// 8- or 16-bit TIFF, one format and depth, in natural order.
    Captures {
        archive: PathBuf,
        dir: PathBuf,
        #[arg(long)]
        station: String,
        #[arg(long, default_value = "pos0")]
        position: String,
        /// A named layout (opencv-graycode[:WxH], gray-columns:W) or a JSON layout file.
        /// Default: opencv-graycode at the station's projector resolution (1024x768 without one).
        #[arg(long)]
        layout: Option<String>,
        /// The frames show the reference object: a capture for `run calibrate`.
        #[arg(long)]
        calibration: bool,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// A range image from another scanner (a range-grid PLY, e.g. the Stanford scans),
    /// placed in the world by --conf (a Stanford .conf) or --pose, to /range/S/P.
    Range {
        archive: PathBuf,
        file: PathBuf,
        /// A Stanford .conf naming the file's pose (bmesh FILE tx ty tz qx qy qz qw).
        #[arg(long, conflicts_with = "pose")]
        conf: Option<PathBuf>,
        #[command(flatten)]
        place: PlaceArgs,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// A mesh or point cloud from another tool (.ply, .obj, .stl) as ground truth
    /// (/truth/NAME, for scoring), as range data (/range/S/P, points only, for fusion) or
    /// as the skin (/skin/net, its vertices the nodes, for fit and deform), scaled to
    /// millimetres and placed by --pose.
    Mesh {
        archive: PathBuf,
        file: PathBuf,
        /// Where the mesh goes.
        #[arg(long = "as", value_enum)]
        as_: MeshAs,
        /// Skin: the spring model.
        #[arg(long, value_enum, default_value_t = Model::Cloth)]
        model: Model,
        /// Skin: remesh the surface to this edge length first (mm; isotropic remeshing,
        /// no slivers), or `keep` its vertices and triangles as they are.
        #[arg(long, default_value = "2", value_name = "MM|keep")]
        spacing: String,
        /// The truth mesh's name (/truth/NAME; default: the file's stem).
        #[arg(long)]
        name: Option<String>,
        #[command(flatten)]
        place: PlaceArgs,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
    /// An OpenCV FileStorage calibration (XML or YAML) as written by procam-calibration.
    Calibration {
        archive: PathBuf,
        file: PathBuf,
        #[arg(long)]
        station: String,
        /// Projector resolution, WIDTHxHEIGHT (the file does not record it).
        #[arg(long, default_value = "1024x768")]
        projector_size: String,
        /// Axes the projector codes, comma-separated.
        #[arg(long, value_enum, value_delimiter = ',', default_value = "column,row")]
        coded: Vec<CodedAxis>,
        /// Station pose in the world.
        #[arg(long, value_enum, default_value_t = World::Upright)]
        world: World,
        /// Print one JSON object: the records written, the seconds taken.
        #[arg(long)]
        json: bool,
    },
}

/// Where imported range data or a mesh goes and how it is placed.
#[derive(Args, Debug)]
pub struct PlaceArgs {
    /// Millimetres per file unit (1000 for metres, as the Stanford scans are).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// The pose: tx,ty,tz,qx,qy,qz,qw (world = scale·(R(q)ᵀ·v + t), file units).
    #[arg(long)]
    pose: Option<String>,
    /// Range data: the station it is filed under.
    #[arg(long, default_value = "imported")]
    station: String,
    /// Range data: the position (default: the file's stem).
    #[arg(long)]
    position: Option<String>,
}

impl PlaceArgs {
    fn placement(&self) -> import::Placement<'_> {
        import::Placement {
            scale: self.scale,
            pose: self.pose.as_deref(),
            station: &self.station,
            position: self.position.as_deref(),
        }
    }
}

/// `rangebody import …`.
pub fn run(cmd: ImportCmd, q: bool) -> Result<()> {
    let (json, what, archive) = match &cmd {
        ImportCmd::Captures { json, archive, .. } => (*json, "import captures", archive.clone()),
        ImportCmd::Range { json, archive, .. } => (*json, "import range", archive.clone()),
        ImportCmd::Mesh { json, archive, .. } => (*json, "import mesh", archive.clone()),
        ImportCmd::Calibration { json, archive, .. } => {
            (*json, "import calibration", archive.clone())
        }
    };
    reported(json, what, Some(&archive), q, |q| {
        let line = match &cmd {
            ImportCmd::Captures {
                archive,
                dir,
                station,
                position,
                layout,
                calibration,
                ..
            } => import::import_captures(
                archive,
                dir,
                station,
                position,
                layout.as_deref(),
                *calibration,
                q,
            )?,
            ImportCmd::Range {
                archive,
                file,
                conf,
                place,
                ..
            } => import::import_range(archive, file, &place.placement(), conf.as_deref(), q)?,
            ImportCmd::Mesh {
                archive,
                file,
                as_,
                model,
                spacing,
                name,
                place,
                ..
            } => import::import_mesh(
                archive,
                file,
                &import::MeshAs {
                    as_: as_.name(),
                    model: model.name(),
                    spacing,
                    name: name.as_deref(),
                },
                &place.placement(),
                q,
            )?,
            ImportCmd::Calibration {
                archive,
                file,
                station,
                projector_size,
                coded,
                world,
                ..
            } => import::import_calibration(
                archive,
                file,
                station,
                projector_size,
                &super::choices::coded_names(coded),
                world.name(),
            )?,
        };
        say(q, line);
        Ok(())
    })
}
