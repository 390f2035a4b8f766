# sim-ctrl/deps: the Python environment the three images share (a venv in /opt/sim-ctrl
# with sim_ctrl's dependencies, no sim_ctrl), built once per set of dependencies.
#
# Built by scripts/build-images (which passes the dependencies' wheels in the build
# context and tags it with a hash of the wheels, this file and the base image);
# buildable with `docker build --network none`: everything comes from wheels built on
# the host. BASE_IMAGE: any image with python3 (3.11) and the venv module, e.g. the
# offline base of scripts/make-base-image. The images in images/*/ start FROM it.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE} AS build
LABEL sim-ctrl.build-stage=1
# pip runs from its own wheel, so the venv needs no ensurepip (15 s faster per build).
COPY deps/ /wheels/deps/
RUN python3 -m venv --without-pip /opt/sim-ctrl \
 && /opt/sim-ctrl/bin/python3 "$(ls /wheels/deps/pip-*.whl)/pip" install --quiet --no-index \
      --no-warn-script-location --find-links /wheels/deps /wheels/deps/*.whl

FROM ${BASE_IMAGE}
COPY --from=build /opt/sim-ctrl /opt/sim-ctrl
ENV PATH=/opt/sim-ctrl/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    LANG=C.UTF-8
LABEL org.opencontainers.image.title="sim-ctrl/deps" \
      org.opencontainers.image.description="sim_ctrl: the dependencies' venv the sim-ctrl images start from"
WORKDIR /tmp
