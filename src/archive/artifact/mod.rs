//! One file per artifact of the archive, its writer beside its reader (as meshio keeps
//! formats). They write and read through the codec (`super::codec`), which takes each
//! dataset's units, dtype and shape from the schema.

mod anatomy;
mod capture;
mod decode;
mod fusion;
mod measurements;
mod pose;
mod range;
mod skin;
mod station;
mod tree;
mod truth;
