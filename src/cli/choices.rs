//! The command line's fixed choices, as `clap::ValueEnum`s: `--help` lists each one's
//! values and a typo is refused while the line is parsed, before any file is opened. Each
//! value keeps the spelling the library takes (and the recorded command lines hold), which
//! `name()` hands on.

/// Defines a fixed choice: the enum, its values' spellings, and `name()`.
macro_rules! choice {
    ($(#[$m:meta])* $ty:ident { $($(#[$vm:meta])* $var:ident = $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
        pub enum $ty {
            $($(#[$vm])* #[value(name = $s)] $var),+
        }
        impl $ty {
            /// The value as spelled on the command line and taken by the library.
            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$var => $s),+
                }
            }
        }
    };
}

choice! {
    /// Where `import mesh` files a mesh.
    MeshAs {
        /// /truth/NAME, for scoring.
        Truth = "truth",
        /// /range/S/P, points only, for fusion.
        Range = "range",
        /// /skin/net: its vertices the nodes.
        Skin = "skin",
    }
}

choice! {
    /// The skin's spring model.
    Model {
        /// The paper's elastic net: springs along the edges.
        Net = "net",
        /// The paper's elastic cloth: edges, shear and bending springs.
        Cloth = "cloth",
    }
}

choice! {
    /// An axis a projector codes.
    CodedAxis {
        /// Column stripes.
        Column = "column",
        /// Row stripes.
        Row = "row",
    }
}

choice! {
    /// A calibrated station's pose in the world.
    World {
        /// The camera looks along +y, z up.
        Upright = "upright",
        /// The camera frame is the world.
        Identity = "identity",
    }
}

choice! {
    /// A built-in phantom.
    Phantom {
        /// The Visible Human leg and foot (needs vhf-lower-limb/).
        Vhf = "vhf",
        /// A few thousand triangles, for fast tests.
        Analytic = "analytic",
    }
}

choice! {
    /// A mesh's up axis.
    Up {
        X = "x",
        Y = "y",
        Z = "z",
    }
}

choice! {
    /// How `picture` draws.
    Style {
        /// The skin shaded.
        Surface = "surface",
        /// Wireframes of bones, calf and fat springs.
        Anatomy = "anatomy",
        /// Bones and calf shaded through the translucent skin.
        Xray = "xray",
        /// A measured state's foot from above and from the side.
        Measurements = "measurements",
    }
}

/// `column,row`-style lists of coded axes, as the library takes them.
pub fn coded_names(axes: &[CodedAxis]) -> String {
    axes.iter().map(|a| a.name()).collect::<Vec<_>>().join(",")
}
