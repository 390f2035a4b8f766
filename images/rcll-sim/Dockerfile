# sim-ctrl/rcll-sim: the simulation base pod: rcll-refbox (simulator + referee) and run-game.
#
# Built by scripts/build-images (which passes the wheels in the build context and
# tags the image with a content hash of the sources and "latest"); buildable with
# `docker build --network none`: everything is installed from wheels built on the host.
# BASE_IMAGE: any image with python3 (3.11) and the venv module, e.g. the offline
# base of scripts/make-base-image.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE} AS build
# The dependencies first, in a layer of their own: a change of sim_ctrl's sources
# rebuilds only the last step. pip runs from its own wheel, so the venv needs no
# ensurepip (15 s faster per build).
COPY deps/ /wheels/deps/
RUN python3 -m venv --without-pip /opt/sim-ctrl \
 && /opt/sim-ctrl/bin/python3 "$(ls /wheels/deps/pip-*.whl)/pip" install --quiet --no-index \
      --no-warn-script-location --find-links /wheels/deps /wheels/deps/*.whl
COPY sim_ctrl/ /wheels/sim_ctrl/
RUN /opt/sim-ctrl/bin/python3 "$(ls /wheels/deps/pip-*.whl)/pip" install --quiet --no-index \
      --no-warn-script-location --no-deps /wheels/sim_ctrl/*.whl

FROM ${BASE_IMAGE}
COPY --from=build /opt/sim-ctrl /opt/sim-ctrl
ENV PATH=/opt/sim-ctrl/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    LANG=C.UTF-8
LABEL org.opencontainers.image.title="sim-ctrl/rcll-sim" \
      org.opencontainers.image.description="sim_ctrl: the simulation base pod: rcll-refbox (simulator + referee) and run-game"
WORKDIR /tmp
CMD ["rcll-refbox", "--help"]
