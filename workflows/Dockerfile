# The image the Kubernetes profile runs: Snakemake's own image plus the rangebody binary
# (static: it needs no libhdf5). Build after `cargo build --release`:
#   docker build -f workflows/Dockerfile -t REGISTRY/rangebody-snakemake:latest .
FROM snakemake/snakemake:v9.27.1
COPY target/release/rangebody /usr/local/bin/rangebody
