#!/usr/bin/env bash
# Fills docker/local/, the build's optional local inputs (never committed), from this machine:
#   - ca-bundle.pem, the CA bundle pip uses on this machine (PIP_CERT, REQUESTS_CA_BUNDLE,
#     SSL_CERT_FILE or the system's): pip inside the build then trusts what the host
#     trusts, a TLS-inspecting proxy included;
#   - with --wheel, the torch CPU wheel found in pip's find-links (PIP_FIND_LINKS, else
#     /opt/wheels): the build then needs no PyTorch index (build with TORCH_INDEX="").
#     --no-wheel takes it out again: a 190 MB wheel in the context slows every build, and a
#     build whose torch layer is cached does not read it.
# Without either the build uses the PyTorch CPU index and the image's own CA certificates.
set -euo pipefail
cd "$(dirname "$0")/local"
for cert in "${PIP_CERT:-}" "${REQUESTS_CA_BUNDLE:-}" "${SSL_CERT_FILE:-}" /etc/ssl/certs/ca-certificates.crt; do
    if [ -n "$cert" ] && [ -f "$cert" ]; then
        cmp -s "$cert" ca-bundle.pem || cp "$cert" ca-bundle.pem
        break
    fi
done
case "${1:-}" in
    --wheel)
        found=
        for dir in ${PIP_FIND_LINKS:-/opt/wheels}; do
            for whl in "$dir"/torch-*+cpu-cp311-*linux*x86_64.whl; do
                [ -f "$whl" ] || continue
                found=1
                [ -f "$(basename "$whl")" ] || ln -f "$whl" . 2>/dev/null || cp "$whl" .
            done
        done
        [ -n "$found" ] || { echo "local-context: no torch CPU wheel in ${PIP_FIND_LINKS:-/opt/wheels}" >&2; exit 1; }
        ;;
    --no-wheel) rm -f torch-*.whl ;;
    "") ;;
    *) echo "usage: $0 [--wheel | --no-wheel]" >&2; exit 2 ;;
esac
