# The essg image: the prebuilt release binaries (essg-learner, essg-actor, essg-router,
# essg-cache) and the libtorch libraries they load, on a local Debian bookworm base.
# There is no registry to pull from: the base is built locally by scripts/docker-base.sh
# (debootstrap minbase, then docker import) and the build context is staged by
# scripts/docker-image.sh (bin/ and lib/, found with ldd), which runs
#   docker build --build-arg BASE=essg-base:bookworm -f deploy/Dockerfile -t essg:latest CONTEXT
# The binaries' rpath points at the build machine's libtorch folder; LD_LIBRARY_PATH, which
# the loader searches first, finds the copies in /opt/essg/lib instead.
ARG BASE=essg-base:bookworm
FROM ${BASE}
# Lets scripts/docker-image.sh prune this image's own untagged predecessors, nothing else.
LABEL org.essg.image=app

# libtorch first: it is large and changes far less often than the binaries.
COPY lib/ /opt/essg/lib/
COPY bin/ /opt/essg/bin/

ENV PATH=/opt/essg/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    LD_LIBRARY_PATH=/opt/essg/lib \
    RUST_BACKTRACE=1

WORKDIR /work
CMD ["essg-learner", "--help"]
