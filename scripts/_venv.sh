# Sourced by scripts/demo and scripts/test: ensure_venv EXTRAS makes .venv from
# pyproject.toml with those extras (comma-separated, may be empty) unless it is up to date.
ensure_venv() {
    local extras="$1" python="${PYTHON:-python3}"
    local stamp=".venv/.robokin-installed"
    local want
    want="$(sha256sum pyproject.toml | cut -c1-16) [${extras}]"
    if [ -x .venv/bin/python ] && [ -f "$stamp" ] && grep -qxF "$want" "$stamp"; then
        return 0
    fi
    # a venv with more extras also serves (test includes all, which the demo asks for)
    if [ -x .venv/bin/python ] && [ -f "$stamp" ] && { [ -z "$extras" ] || [ "$extras" = all ]; } \
        && grep -qxE "$(sha256sum pyproject.toml | cut -c1-16) \[(test|all)\]" "$stamp"; then
        return 0
    fi
    echo "robokin: setting up .venv (first use, or pyproject.toml changed) ..." >&2
    [ -x .venv/bin/python ] || "$python" -m venv .venv
    local spec="." log=".venv/install.log"
    [ -n "$extras" ] && spec=".[${extras}]"
    # pip's and setuptools' chatter goes to the log; it is shown only when the install fails
    if ! { .venv/bin/python -m pip install --upgrade pip \
        && .venv/bin/python -m pip install -e "$spec"; } >"$log" 2>&1; then
        tail -n 40 "$log" >&2
        echo "robokin: installing into .venv failed (whole log: $log)" >&2
        return 1
    fi
    echo "$want" > "$stamp"
}

# ensure_kernels compiles robokin's numba kernels ahead of time (python -m robokin.kinematics.aot) unless
# a build of the current kernels is there: a minute or two once, a few milliseconds after.
# A failed build is said, and numba then compiles the kernels when they are first used.
ensure_kernels() {
    .venv/bin/python -m robokin.kinematics.aot || true
}
