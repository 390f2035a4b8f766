# sim-ctrl/controller: run-sim-jobs and the other tournament commands, for running the controller in a cluster.
#
# Built by scripts/build-images FROM sim-ctrl/deps (images/deps/Dockerfile: the
# dependencies' venv, built once), with sim_ctrl's wheel in the build context; tagged
# with a content hash of the sources and "latest"; buildable with
# `docker build --network none`.
ARG DEPS_IMAGE=sim-ctrl/deps:latest
FROM ${DEPS_IMAGE}
COPY sim_ctrl/ /wheels/sim_ctrl/
RUN python3 -m pip install --quiet --no-index --no-cache-dir --no-warn-script-location --no-deps \
      --disable-pip-version-check /wheels/sim_ctrl/*.whl \
 && rm -rf /wheels
LABEL org.opencontainers.image.title="sim-ctrl/controller" \
      org.opencontainers.image.description="sim_ctrl: run-sim-jobs and the other tournament commands, for running the controller in a cluster"
CMD ["run-sim-jobs", "--help"]
