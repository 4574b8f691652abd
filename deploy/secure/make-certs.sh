#!/usr/bin/env bash
# Makes the secure dqdmp layout in OUTDIR: a development CA, one certificate and key per role
# (router mocap robot server viewer; the role is the certificate's common name) and, beside
# them, the native Zenoh configurations router.json5, mocap.json5, robot.json5, server.json5
# and viewer.json5 with absolute paths filled in. The router listens on QUIC (TLS 1.3) only,
# requires a client certificate signed by the CA (mutual TLS) and enforces Zenoh access
# control: every message is denied unless the client's role allows it (see deploy/README.md).
#
# usage: make-certs.sh OUTDIR [options]
#   --listen quic/HOST:PORT  where the router listens (default quic/127.0.0.1:7447); tls/ is
#                            accepted too, but Zenoh 1.10's TLS link delays the arm's 1 kHz
#                            command streams (deploy/README.md): use it for viewers only
#   --connect quic/HOST:PORT where the clients connect (default: the listen address, with
#                            0.0.0.0 or [::] replaced by 127.0.0.1); same scheme as --listen
#   --san DNS:NAME|IP:ADDR   another name clients may use for the router (repeatable); the
#                            connect host, localhost and 127.0.0.1 are always in the router's
#                            certificate
#   --router-elsewhere       the router runs on another machine: do not check that this one
#                            has the --listen address
#   --anonymous tcp/HOST:PORT  also a plain-TCP listener on the router whose clients, with no
#                            certificate, get exactly the viewer's read-only rights (off by
#                            default)
#   --namespace ROOT         the dqdmp key root the rules cover (default dqdmp)
#   --days N                 certificate lifetime (default 365)
#
# An existing OUTDIR/ca.key is reused (certificates already handed out stay valid); every
# role certificate and configuration is written anew. Keep ca.key off the hosts: only the
# machine that issues certificates needs it.
set -eu

die() {
    echo "make-certs.sh: $*" >&2
    exit 2
}

[ $# -ge 1 ] || die "usage: make-certs.sh OUTDIR [--listen quic/HOST:PORT] [--connect quic/HOST:PORT] [--san DNS:NAME|IP:ADDR]... [--router-elsewhere] [--anonymous tcp/HOST:PORT] [--namespace ROOT] [--days N]"
OUT=$1
shift
LISTEN=quic/127.0.0.1:7447
CONNECT=
ANON=
ROOT=dqdmp
DAYS=365
EXTRA_SANS=
LOCAL_ROUTER=1
while [ $# -gt 0 ]; do
    case $1 in
    --router-elsewhere)
        LOCAL_ROUTER=
        shift
        continue
        ;;
    esac
    [ $# -ge 2 ] || die "$1 needs a value"
    case $1 in
    --listen) LISTEN=$2 ;;
    --connect) CONNECT=$2 ;;
    --san) EXTRA_SANS="$EXTRA_SANS,$2" ;;
    --anonymous) ANON=$2 ;;
    --namespace) ROOT=$2 ;;
    --days) DAYS=$2 ;;
    *) die "unknown option $1" ;;
    esac
    shift 2
done

command -v openssl >/dev/null 2>&1 || die "openssl not found (apt-get install openssl)"

# Endpoint parts: SCHEME/HOST:PORT with HOST a name, an IPv4 address or [IPv6].
scheme_of() { echo "${1%%/*}"; }
host_of() {
    local h=${1#*/}
    h=${h%:*}
    h=${h#[}
    echo "${h%]}"
}
port_of() { echo "${1##*:}"; }
is_ipv4() { echo "$1" | grep -Eq '^([0-9]{1,3}\.){3}[0-9]{1,3}$'; }
is_ip() { is_ipv4 "$1" || case $1 in *:*) true ;; *) false ;; esac; }
is_wildcard() { [ "$1" = 0.0.0.0 ] || [ "$1" = :: ]; }
# Checks one endpoint's syntax; $1 the option, $2 the endpoint, $3 the schemes allowed.
check_endpoint() {
    local s h p
    case $2 in */*:*) ;; *) die "$1 wants SCHEME/HOST:PORT (e.g. quic/198.51.100.13:7447), got '$2'" ;; esac
    s=$(scheme_of "$2")
    h=$(host_of "$2")
    p=$(port_of "$2")
    echo " $3 " | grep -q " $s " || die "$1: scheme '$s' in '$2' is not one of: $3"
    case $p in '' | *[!0-9]*) die "$1: port '$p' in '$2' is not a number" ;; esac
    [ "$p" -ge 1 ] && [ "$p" -le 65535 ] || die "$1: port $p in '$2' is outside 1-65535"
    [ -n "$h" ] || die "$1: no host in '$2'"
    if is_ipv4 "$h"; then
        for o in $(echo "$h" | tr . ' '); do
            [ "$o" -le 255 ] || die "$1: '$h' in '$2' is not an IPv4 address"
        done
    elif ! is_ip "$h"; then
        echo "$h" | grep -Eq '^[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$' ||
            die "$1: '$h' in '$2' is neither an IP address nor a host name"
    fi
}

check_endpoint --listen "$LISTEN" "quic tls"
[ -z "$ANON" ] || check_endpoint --anonymous "$ANON" "tcp"
case $DAYS in '' | *[!0-9]*) die "--days wants a number, got $DAYS" ;; esac
# The root is one or more '/'-separated names, as dqdmp's --namespace.
echo "$ROOT" | grep -Eq '^[A-Za-z0-9_.-]{1,64}(/[A-Za-z0-9_.-]{1,64})*$' ||
    die "--namespace wants names of [A-Za-z0-9_.-] separated by '/', got $ROOT"
SCHEME=$(scheme_of "$LISTEN")
LHOST=$(host_of "$LISTEN")
if [ -z "$CONNECT" ]; then
    if is_wildcard "$LHOST"; then
        CONNECT="$SCHEME/127.0.0.1:$(port_of "$LISTEN")"
    else
        CONNECT=$LISTEN
    fi
fi
check_endpoint --connect "$CONNECT" "$SCHEME"
HOST=$(host_of "$CONNECT")
is_wildcard "$HOST" && die "--connect: clients cannot connect to the wildcard address $HOST; give the router's address or name"
[ "$(port_of "$CONNECT")" = "$(port_of "$LISTEN")" ] ||
    die "--connect port $(port_of "$CONNECT") is not the --listen port $(port_of "$LISTEN")"
# A router bound to one address is reached only there.
if is_ip "$LHOST" && ! is_wildcard "$LHOST" && is_ip "$HOST" && [ "$HOST" != "$LHOST" ]; then
    die "--connect $CONNECT: the router listens on $LHOST only, so clients cannot reach it at $HOST"
fi
# The router can only bind an address this machine has (checked where it can be).
if [ -n "$LOCAL_ROUTER" ] && is_ip "$LHOST" && ! is_wildcard "$LHOST" && command -v ip >/dev/null 2>&1; then
    ip -o addr show 2>/dev/null | awk '{print $4}' | sed 's#/.*##' | grep -qxF "$LHOST" ||
        die "--listen $LISTEN: this machine has no address $LHOST, so a router here cannot listen on it (run this on the router host, listen on 0.0.0.0, or add --router-elsewhere)"
fi

# The router certificate names every host a client may connect to (clients check it).
if is_ip "$HOST"; then
    SANS="IP:$HOST"
else
    SANS="DNS:$HOST"
fi
SANS="$SANS,DNS:localhost,IP:127.0.0.1$EXTRA_SANS"

mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
case $OUT in *'"'* | *'\'*) die "OUTDIR may not contain a quote or a backslash: $OUT" ;; esac
umask 077
cd "$OUT"
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
# openssl's chatter is hidden; its messages are shown when it fails.
quiet() {
    "$@" 2>"$TMP/err" || {
        cat "$TMP/err" >&2
        die "failed: $*"
    }
}

if [ ! -f ca.key ] || [ ! -f ca.pem ]; then
    quiet openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out ca.key
    quiet openssl req -x509 -new -key ca.key -sha256 -days "$DAYS" -subj "/CN=dqdmp development CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash" -out ca.pem
fi

issue() { # role, extended key usage, subjectAltName (may be empty)
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=$2"
        echo "subjectKeyIdentifier=hash"
        echo "authorityKeyIdentifier=keyid"
        [ -z "$3" ] || echo "subjectAltName=$3"
    } >"$TMP/$1.ext"
    quiet openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1.key"
    quiet openssl req -new -key "$1.key" -subj "/CN=$1" -out "$TMP/$1.csr"
    quiet openssl x509 -req -in "$TMP/$1.csr" -CA ca.pem -CAkey ca.key -sha256 -days "$DAYS" \
        -set_serial "0x$(openssl rand -hex 16)" -extfile "$TMP/$1.ext" -out "$1.pem"
}

issue router serverAuth,clientAuth "$SANS"
# Clients verify the router's name: its certificate must name the host they connect to.
if is_ip "$HOST"; then check="-checkip"; else check="-checkhost"; fi
openssl x509 -in router.pem -noout "$check" "$HOST" 2>/dev/null | grep -q "does match" ||
    die "the router certificate does not name the --connect host $HOST (--san $SANS)"
for role in mocap robot server viewer; do
    issue "$role" clientAuth ""
done
chmod 644 ca.pem ./*.pem

R=$ROOT
# One access-control rule: id, messages, flows, key expressions (JSON5 lists without brackets).
rule() {
    printf '      { id: "%s", permission: "allow", messages: [%s], flows: [%s],\n        key_exprs: [%s] },\n' "$1" "$2" "$3" "$4"
}
# The message pairs a client needs for each kind of use of a key (the router checks the
# client's messages coming in and what it forwards to the client going out).
publish() { # id, keys: the client puts; it is told which subscribers exist
    rule "$1-put" '"put"' '"ingress"' "$2"
    rule "$1-put-interest" '"declare_subscriber"' '"egress"' "$2"
}
subscribe() { # id, keys: the client subscribes and receives the samples
    rule "$1-sub" '"declare_subscriber"' '"ingress"' "$2"
    rule "$1-sub-samples" '"put"' '"egress"' "$2"
}
serve() { # id, keys: the client declares a queryable, gets the queries, replies
    rule "$1-serve" '"declare_queryable", "reply"' '"ingress"' "$2"
    rule "$1-serve-queries" '"query"' '"egress"' "$2"
}
call() { # id, keys: the client queries and receives the replies
    rule "$1-call" '"query"' '"ingress"' "$2"
    rule "$1-call-replies" '"reply", "declare_queryable"' '"egress"' "$2"
}
token() { # id, keys: the client declares liveliness tokens
    rule "$1-token" '"liveliness_token"' '"ingress"' "$2"
}
watch() { # id, keys: the client watches liveliness tokens
    rule "$1-watch" '"declare_liveliness_subscriber", "liveliness_query"' '"ingress"' "$2"
    rule "$1-watch-tokens" '"liveliness_token"' '"egress"' "$2"
}
health() { # id, services: the liveliness token and health queryable of each service
    id=$1
    shift
    keys=
    for s in "$@"; do
        keys="$keys${keys:+, }\"$R/@health/$s/*\""
    done
    token "$id-health" "$keys"
    # Declaring the queryable and replying stay on the role's own keys; the queries it may
    # receive cover every health key, because the router only forwards a query on a key the
    # rule includes, and a health probe asks for all of them at once (dqdmp/@health/**).
    rule "$id-health-serve" '"declare_queryable", "reply"' '"ingress"' "$keys"
    rule "$id-health-queries" '"query"' '"egress"' "$HEALTH_ALL"
}

POSES="\"$R/mocap/**\""
SETPOINTS="\"$R/teleop/**\""
STATES="\"$R/arm/*/state\""
COMMANDS="\"$R/arm/*/command\""
# control/* covers every arm control operation, present and future (state, reset,
# move_to_joints, stop, lease, ...).
CONTROL="\"$R/arm/*/control/*\""
# The operator's resume of teleoperation, served by the filter (robot), called by the
# gateway or an operator's tool (server). Not under teleop/** for the viewer: that rule lets
# it subscribe, never query.
RESUME="\"$R/teleop/*/resume\""
# skills/@arms is a verbatim chunk (the arms as the skills service sees them): skills/** does
# not cover it.
SKILLS="\"$R/skills/**\", \"$R/skills/@arms\", \"$R/executions/**\", \"$R/demonstrations/**\", \"$R/recordings/**\""
HEALTH_ALL="\"$R/@health/**\""

rule_ids() { # the ids of the rules a function prints
    "$@" | sed -n 's/^ *{ id: "\([^"]*\)".*/"\1"/p' | paste -sd, - | sed 's/,/, /g'
}
mocap_rules() {
    publish mocap-poses "$POSES"
    health mocap mocap
}
robot_rules() {
    subscribe robot-poses "$POSES"
    subscribe robot-commands "$COMMANDS"
    subscribe robot-states "$STATES"
    publish robot-setpoints "$SETPOINTS"
    publish robot-states "$STATES"
    publish robot-commands "$COMMANDS"
    serve robot-control "$CONTROL"
    # The filter takes the arm's lease and reads its state through the control queries.
    call robot-control "$CONTROL"
    serve robot-resume "$RESUME"
    health robot filter arm
}
server_rules() {
    publish server-commands "$COMMANDS"
    call server-control "$CONTROL"
    call server-resume "$RESUME"
    subscribe server-states "$STATES"
    subscribe server-poses "$POSES"
    subscribe server-setpoints "$SETPOINTS"
    serve server-skills "$SKILLS"
    call server-skills "$SKILLS"
    health server skills gateway
    watch server-health "$HEALTH_ALL"
    call server-health "$HEALTH_ALL"
}
viewer_rules() {
    subscribe viewer-poses "$POSES"
    subscribe viewer-setpoints "$SETPOINTS"
    subscribe viewer-states "$STATES"
}

LISTEN_LIST="\"$LISTEN\""
ANON_SUBJECT=
ANON_NOTE="// No anonymous listener (make-certs.sh --anonymous tcp/HOST:PORT adds one)."
if [ -n "$ANON" ]; then
    LISTEN_LIST="$LISTEN_LIST, \"$ANON\""
    ANON_SUBJECT='      // Plain TCP, no certificate: the viewer'"'"'s read-only rights, nothing more.
      { id: "anonymous", link_protocols: ["tcp"] },'
    ANON_NOTE="// $ANON: plain TCP, no certificate, viewer rights only (read-only)."
fi
VIEWER_SUBJECTS='"viewer"'
[ -z "$ANON" ] || VIEWER_SUBJECTS='"viewer", "anonymous"'

cat >router.json5 <<EOF
// The dqdmp router of the secure layout (written by deploy/secure/make-certs.sh).
// Zenoh's own configuration schema: \`dqdmp router --zenoh-config $OUT/router.json5\`,
// or an existing zenohd 1.10: \`zenohd -c $OUT/router.json5\`.
// $SCHEME only (TLS 1.3), client certificates signed by the CA required (mutual TLS), and access control:
// every message is denied unless the sender's certificate common name (its role) allows it.
$ANON_NOTE
{
  mode: "router",
  listen: { endpoints: [$LISTEN_LIST] },
  connect: { endpoints: [] },
  scouting: { multicast: { enabled: false } },
  transport: {
    link: {
      // A peer that dies over QUIC sends nothing (no TCP reset), so the other side learns it
      // only when the lease it announced runs out: 3 s instead of Zenoh's 10 s, so a
      // restarted router is back in use seconds sooner (a keep-alive every 750 ms).
      tx: { lease: 3000, keep_alive: 4 },
      // Zenoh's QUIC and TLS links both read their certificates from this section.
      tls: {
        root_ca_certificate: "$OUT/ca.pem",
        listen_certificate: "$OUT/router.pem",
        listen_private_key: "$OUT/router.key",
        enable_mtls: true,
        close_link_on_expiration: true,
      },
    },
  },
  access_control: {
    enabled: true,
    default_permission: "deny",
    rules: [
$(mocap_rules)
$(robot_rules)
$(server_rules)
$(viewer_rules)
    ],
    subjects: [
      { id: "mocap", cert_common_names: ["mocap"] },
      { id: "robot", cert_common_names: ["robot"] },
      { id: "server", cert_common_names: ["server"] },
      { id: "viewer", cert_common_names: ["viewer"] },
$ANON_SUBJECT
    ],
    policies: [
      // mocap: publishes poses.
      { id: "mocap", subjects: ["mocap"], rules: [$(rule_ids mocap_rules)] },
      // robot (filter + arm): reads poses, publishes set-points, arm states and teleop
      // commands, serves the arm control queries (and the filter calls them), serves the
      // teleoperation resume.
      { id: "robot", subjects: ["robot"], rules: [$(rule_ids robot_rules)] },
      // server (skills + gateway): commands the arms, queries their control, resumes
      // teleoperation, reads their states (and poses, set-points for recordings), serves and
      // queries the skills keys.
      { id: "server", subjects: ["server"], rules: [$(rule_ids server_rules)] },
      // viewer: reads poses, set-points and arm states; nothing else.
      { id: "viewer", subjects: [$VIEWER_SUBJECTS], rules: [$(rule_ids viewer_rules)] },
    ],
  },
}
EOF

for role in mocap robot server viewer; do
    cat >"$role.json5" <<EOF
// The $role role of the secure dqdmp layout (written by deploy/secure/make-certs.sh): a
// Zenoh client of the router at $CONNECT, authenticated by its certificate (common name
// "$role"). \`dqdmp <service> --zenoh-config $OUT/$role.json5\`; any Zenoh 1.10 client
// (Python: zenoh.Config.from_file) works with it too.
{
  mode: "client",
  // Retry often: over QUIC a router that is down does not refuse the connection (UDP), so
  // each attempt waits for its timeout, and Zenoh's default back-off (up to 4 s between
  // attempts) would add seconds to every router restart.
  connect: {
    endpoints: ["$CONNECT"],
    retry: { period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 },
  },
  listen: { endpoints: [] },
  scouting: { multicast: { enabled: false } },
  transport: {
    link: {
      // A peer that dies over QUIC sends nothing (no TCP reset), so the other side learns it
      // only when the lease it announced runs out: 3 s instead of Zenoh's 10 s, so a
      // restarted router is back in use seconds sooner (a keep-alive every 750 ms).
      tx: { lease: 3000, keep_alive: 4 },
      // Zenoh's QUIC and TLS links both read their certificates from this section.
      tls: {
        root_ca_certificate: "$OUT/ca.pem",
        enable_mtls: true,
        connect_certificate: "$OUT/$role.pem",
        connect_private_key: "$OUT/$role.key",
        verify_name_on_connect: true,
        close_link_on_expiration: true,
      },
    },
  },
}
EOF
done
chmod 644 ./*.json5
echo "wrote $OUT: ca.pem, {router,mocap,robot,server,viewer}.{pem,key,json5}; router at $LISTEN${ANON:+ and $ANON (anonymous, read-only)}, clients connect to $CONNECT"
