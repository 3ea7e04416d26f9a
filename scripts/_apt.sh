# Sourced by scripts/browser.sh and scripts/slurm.sh: install Debian packages with apt-get
# (as root, or with sudo). apt_install SCRIPT WHAT PACKAGE...: WHAT names what is missing
# and what fails without it, for the one-line error where there is no apt-get.
apt_install() {
  local script=$1 what=$2
  shift 2
  if ! command -v apt-get >/dev/null; then
    echo "$script: no apt-get here; install $what" >&2
    exit 1
  fi
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  echo "installing $* (apt-get) for the tests"
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
}
