#!/usr/bin/env bash
# Makes what a secured essg deployment needs (deploy/zenoh/secure/) in DIR:
#
#   ca.pem, ca-key.pem           a throwaway certificate authority (EC P-256, 825 days)
#   router.pem, router-key.pem   the router's certificate, signed by it: CN router, SAN
#                                DNS:router (the compose service), DNS:localhost,
#                                IP:127.0.0.1 and any --san given
#   credentials.txt              the router's user/password dictionary (`user:password`
#                                lines): learner, actor, monitor and actor-ID per --actor
#                                with random passwords
#   router.json5, learner.json5, actor.json5, monitor.json5
#                                deploy/zenoh/secure/*.json5 with @CERTS@ set to the
#                                folder as the processes see it and @PASSWORD@ to each
#                                user's password
#   actor-ID.json5               per --actor ID: the actor config with its own user
#                                actor-ID; the router lets that user publish rollouts and
#                                announce itself only under essg/<run>/rollout/ID and
#                                essg/<run>/alive/actor/ID (run essg-actor --id ID)
#
# usage: scripts/make-certs.sh DIR [--mount PATH] [--san NAME]... [--actor ID]...
#   --mount PATH  where DIR is seen by the processes (e.g. /certs inside containers that
#                 mount it there); default: DIR's absolute path
#   --san NAME    a further DNS name or IP address of the router (repeatable)
#   --actor ID    an actor identity (repeatable; letters, digits, - and _)
#
# Idempotent: an existing CA and passwords are kept; the router's certificate is kept
# while it verifies against the CA and was made for the same names; the configs are
# rendered again (same inputs, same files). Delete DIR to start over. Keys and
# credentials are readable by their owner only (mode 600).
set -euo pipefail

usage() { echo "usage: $0 DIR [--mount PATH] [--san NAME]... [--actor ID]..." >&2; exit 2; }
[ $# -ge 1 ] || usage
DIR=$1
shift
MOUNT=""
EXTRA=()
ACTORS=()
while [ $# -gt 0 ]; do
    case "$1" in
        --mount) [ $# -ge 2 ] || usage; MOUNT=$2; shift 2 ;;
        --san) [ $# -ge 2 ] || usage; EXTRA+=("$2"); shift 2 ;;
        --actor)
            [ $# -ge 2 ] || usage
            [[ $2 =~ ^[A-Za-z0-9_-]{1,64}$ ]] || { echo "$0: --actor $2: use 1-64 letters, digits, - and _" >&2; exit 2; }
            ACTORS+=("$2"); shift 2 ;;
        *) usage ;;
    esac
done
command -v openssl >/dev/null || { echo "$0: openssl is needed" >&2; exit 1; }
TEMPLATES="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/deploy/zenoh/secure"
[ -f "$TEMPLATES/router.json5" ] || { echo "$0: $TEMPLATES/router.json5 is missing" >&2; exit 1; }

mkdir -p "$DIR"
DIR=$(cd "$DIR" && pwd)
MOUNT=${MOUNT:-$DIR}
umask 077
cd "$DIR"

# Subject alternative names of the router's certificate.
SAN="DNS:router,DNS:localhost,IP:127.0.0.1"
for n in "${EXTRA[@]+"${EXTRA[@]}"}"; do
    if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then SAN="$SAN,IP:$n"; else SAN="$SAN,DNS:$n"; fi
done

# The CA.
if [ ! -s ca.pem ] || [ ! -s ca-key.pem ]; then
    rm -f ca.pem ca-key.pem router.pem router-key.pem router.san
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out ca-key.pem 2>/dev/null
    openssl req -x509 -new -key ca-key.pem -sha256 -days 825 -subj "/CN=essg throwaway CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash" \
        -out ca.pem
    echo "make-certs: made a CA in $DIR/ca.pem"
fi

# The router's certificate.
if [ ! -s router.pem ] || [ ! -s router-key.pem ] || [ "$(cat router.san 2>/dev/null)" != "$SAN" ] \
    || ! openssl verify -CAfile ca.pem router.pem >/dev/null 2>&1; then
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out router-key.pem 2>/dev/null
    openssl req -new -key router-key.pem -subj "/CN=router" -out router.csr
    cat > router.ext <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth
subjectAltName=$SAN
authorityKeyIdentifier=keyid
subjectKeyIdentifier=hash
EOF
    openssl x509 -req -in router.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -sha256 -days 825 \
        -extfile router.ext -out router.pem 2>/dev/null
    rm -f router.csr router.ext ca.srl
    echo "$SAN" > router.san
    echo "make-certs: made the router's certificate $DIR/router.pem ($SAN)"
fi

# Credentials: keep existing passwords, add missing users.
touch credentials.txt
for u in learner actor monitor ${ACTORS[@]+"${ACTORS[@]/#/actor-}"}; do
    if ! grep -q "^$u:." credentials.txt; then
        echo "$u:$(openssl rand -hex 16)" >> credentials.txt
        echo "make-certs: added user $u to $DIR/credentials.txt"
    fi
done
password() { grep "^$1:" credentials.txt | head -n1 | cut -d: -f2-; }

# The configs.
esc() { printf '%s' "$1" | sed -e 's/[\\|&]/\\&/g'; }
render() { # template, output, password
    # Only quoted placeholders: the templates' comments name them too.
    sed -e "s|\"@CERTS@/|\"$(esc "$MOUNT")/|g" -e "s|\"@PASSWORD@\"|\"$(esc "$3")\"|g" "$TEMPLATES/$1" > "$2.tmp"
    mv "$2.tmp" "$2"
}
render router.json5 router.json5 ""
# Per-actor identities: each actor-ID user gets the shared actor rules that read and ask,
# and publishes and announces only under its own id (the markers of router.json5).
rules="" subjects="" policies=""
for id in ${ACTORS[@]+"${ACTORS[@]}"}; do
    r=$id
    rules+="      { id: \"actor_${r}_publishes_own_rollouts\", messages: [\"put\"], flows: [\"ingress\"], permission: \"allow\", key_exprs: [\"essg/*/rollout/$id\"] },\n"
    rules+="      { id: \"actor_${r}_announces_own_id\", messages: [\"liveliness_token\"], flows: [\"ingress\"], permission: \"allow\", key_exprs: [\"essg/*/alive/actor/$id\"] },\n"
    subjects+="      { id: \"actor_$r\", usernames: [\"actor-$id\"] },\n"
    policies+="      { id: \"actor_${r}_policy\", subjects: [\"actor_$r\"], rules: [\"actor_${r}_publishes_own_rollouts\", \"actor_${r}_announces_own_id\", \"actor_subscribes_weights\", \"actor_asks_learner\", \"actor_watches_learner\", \"actor_receives_weights\", \"actor_receives_replies\", \"actor_sees_learner_token\", \"actor_sees_rollout_subscriber\"] },\n"
done
awk -v rules="$rules" -v subjects="$subjects" -v policies="$policies" '
    /\/\/ @ACTOR_RULES@/ { printf "%s", rules; next }
    /\/\/ @ACTOR_SUBJECTS@/ { printf "%s", subjects; next }
    /\/\/ @ACTOR_POLICIES@/ { printf "%s", policies; next }
    { print }' router.json5 > router.json5.tmp && mv router.json5.tmp router.json5
render learner.json5 learner.json5 "$(password learner)"
render actor.json5 actor.json5 "$(password actor)"
for id in ${ACTORS[@]+"${ACTORS[@]}"}; do
    render actor.json5 "actor-$id.json5" "$(password "actor-$id")"
    sed -i -e "s|user: \"actor\"|user: \"actor-$id\"|" -e "s|as user \`actor\`|as user \`actor-$id\` (essg-actor --id $id)|" "actor-$id.json5"
    chmod 600 "actor-$id.json5"
done
render monitor.json5 monitor.json5 "$(password monitor)"
# Certificates are public; keys, passwords and the configs that carry them are not.
chmod 644 ca.pem router.pem router.json5
chmod 600 ca-key.pem router-key.pem credentials.txt learner.json5 actor.json5 monitor.json5
echo "make-certs: $DIR ready (configs refer to $MOUNT)"
