#!/usr/bin/env bash
# Makes the secure dqdmp layout in OUTDIR: a development CA, one certificate and key per role
# (router mocap robot server viewer; the role is the certificate's common name) and, beside
# them, the native Zenoh configurations router.json5, mocap.json5, robot.json5, server.json5
# and viewer.json5 with absolute paths filled in. The router listens on TLS only, requires a
# client certificate signed by the CA (mutual TLS) and enforces Zenoh access control: every
# message is denied unless the client's role allows it (see deploy/README.md).
#
# usage: make-certs.sh OUTDIR [options]
#   --listen tls/HOST:PORT   where the router listens (default tls/127.0.0.1:7447)
#   --connect tls/HOST:PORT  where the clients connect (default: the listen address, with
#                            0.0.0.0 or [::] replaced by 127.0.0.1)
#   --san DNS:NAME|IP:ADDR   another name clients may use for the router (repeatable); the
#                            connect host, localhost and 127.0.0.1 are always in the router's
#                            certificate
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

[ $# -ge 1 ] || die "usage: make-certs.sh OUTDIR [--listen tls/HOST:PORT] [--connect tls/HOST:PORT] [--san DNS:NAME|IP:ADDR]... [--anonymous tcp/HOST:PORT] [--namespace ROOT] [--days N]"
OUT=$1
shift
LISTEN=tls/127.0.0.1:7447
CONNECT=
ANON=
ROOT=dqdmp
DAYS=365
EXTRA_SANS=
while [ $# -gt 0 ]; do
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
case $LISTEN in tls/*:*) ;; *) die "--listen wants tls/HOST:PORT, got $LISTEN" ;; esac
case $ANON in "" | tcp/*:*) ;; *) die "--anonymous wants tcp/HOST:PORT, got $ANON" ;; esac
case $DAYS in '' | *[!0-9]*) die "--days wants a number, got $DAYS" ;; esac
# The root is one or more '/'-separated names, as dqdmp's --namespace.
echo "$ROOT" | grep -Eq '^[A-Za-z0-9_.-]{1,64}(/[A-Za-z0-9_.-]{1,64})*$' ||
    die "--namespace wants names of [A-Za-z0-9_.-] separated by '/', got $ROOT"
if [ -z "$CONNECT" ]; then
    CONNECT=$(echo "$LISTEN" | sed -e 's#^tls/0\.0\.0\.0:#tls/127.0.0.1:#' -e 's#^tls/\[::\]:#tls/127.0.0.1:#')
fi
case $CONNECT in tls/*:*) ;; *) die "--connect wants tls/HOST:PORT, got $CONNECT" ;; esac

# The router certificate names every host a client may connect to (clients check it).
HOST=${CONNECT#tls/}
HOST=${HOST%:*}
HOST=${HOST#[}
HOST=${HOST%]}
if echo "$HOST" | grep -Eq '^[0-9.]+$|:'; then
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
// TLS only, client certificates signed by the CA required (mutual TLS), and access control:
// every message is denied unless the sender's certificate common name (its role) allows it.
$ANON_NOTE
{
  mode: "router",
  listen: { endpoints: [$LISTEN_LIST] },
  connect: { endpoints: [] },
  scouting: { multicast: { enabled: false } },
  transport: {
    link: {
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
  connect: { endpoints: ["$CONNECT"] },
  listen: { endpoints: [] },
  scouting: { multicast: { enabled: false } },
  transport: {
    link: {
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
