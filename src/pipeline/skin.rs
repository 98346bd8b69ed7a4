//! `run skin`: the fused surface sampled into the skin's spring net (`/skin/net`).

use super::params::{Key, Kind, Spec};
use super::{Ctx, Invocation, Job, NoOptions, Stage};
use crate::archive::Archive;
use crate::error::Result;
use crate::fuse::Fused;
use crate::skin::{SkinNet, SkinParams};

pub struct Skin;

impl Stage for Skin {
    const NAME: &'static str = "skin";
    const SPEC: Spec = &[
        Key::new(
            "spacing",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "sampling size: one node per cell of this size the surface crosses (mm)",
        )
        .flag("spacing"),
        Key::new(
            "model",
            Kind::Choice(&[("net", "net"), ("cloth", "cloth")]),
            "the paper's elastic net or its elastic cloth",
        )
        .flag("model"),
        Key::new(
            "cloth_step",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "sample step along a cloth ring (mm)",
        ),
        Key::new(
            "k",
            Kind::Num {
                min: 0.0,
                open: true,
            },
            "spring constant (a scale)",
        ),
    ];
    type Options = NoOptions;
    type Params = SkinParams;
    type Input = (Fused, crate::fuse::SurfaceMesh);
    type Work = SkinNet;

    fn jobs(a: &Archive, _: &Invocation, _: &NoOptions) -> Result<Vec<Job>> {
        Ok(vec![Job {
            output: "skin/net".into(),
            inputs: a.datasets_under("fusion"),
            ..Default::default()
        }])
    }

    fn read(a: &Archive, _: &Job, _: &NoOptions, _: &SkinParams) -> Result<Self::Input> {
        let f = a.read_fusion()?;
        let m = a.read_fusion_mesh(Some(&f))?;
        Ok((f, m))
    }

    fn estimate((f, _): &Self::Input, p: &SkinParams) -> Option<(u64, String)> {
        // nodes: one per spacing² of the surface, which its points sample at one per voxel²
        let voxel = f.voxel;
        let nodes = f.surface.len() as f64 * (voxel / p.spacing).powi(2).max(1.0 / 64.0);
        // a node, its normal, 13 springs, two faces, the solver's arrays: ≈ 600 B
        Some((
            (600.0 * nodes) as u64,
            format!("about {nodes:.2e} nodes at {} mm", p.spacing),
        ))
    }

    fn compute((f, m): Self::Input, _: &NoOptions, p: &SkinParams, cx: &Ctx) -> Result<SkinNet> {
        let net = crate::skin::net_from_fusion(&f, &m, p.spacing).map_err(cx.fail())?;
        cx.bar.inc(1);
        Ok(net)
    }

    fn write(
        a: &Archive,
        _: &Job,
        _: &NoOptions,
        p: &SkinParams,
        net: &SkinNet,
    ) -> Result<serde_json::Value> {
        a.write_skin(net, p, "/fusion")?;
        Ok(serde_json::to_value(p).expect("json"))
    }

    fn summary(_: &Job, _: &NoOptions, p: &SkinParams, net: &SkinNet) -> String {
        let (two, other) = crate::geometry::edge_sharing(&net.faces);
        format!(
            "skin ({:?}) at {} mm: {} nodes, {} springs, {} faces ({:.2}% of edges shared by two faces)",
            p.model,
            p.spacing,
            net.nodes.len(),
            net.springs.len(),
            net.faces.len(),
            100.0 * two as f64 / (two + other).max(1) as f64
        )
    }
}
