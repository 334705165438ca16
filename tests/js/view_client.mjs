// A Foxglove WebSocket client built only from Foxglove's npm packages (@foxglove/ws-protocol's FoxgloveClient,
// @foxglove/rosmsg's parser, @foxglove/rosmsg2-serialization's CDR reader and writer), driven against hogan-view
// by tests/test_view.py and benchmarks/bench_view.py. Node 20: run with --experimental-websocket.
//
// node --experimental-websocket view_client.mjs URL PLAN_JSON
// PLAN: {subscribe: "all" | [topics], call_start: bool, set_b: [4 numbers] | null, set_b_after: n pots,
//        set_k: [4 numbers] | null, idle_end_s: s without pots (after some) that ends the session,
//        max_s: wall s, keep: [topics whose decoded messages are printed]}
// Output: JSON lines on stdout, one per event ({"event": ...}); the last is {"event": "summary", ...}.
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS packages: their default export
import rosmsg from "@foxglove/rosmsg";
import rosmsg2 from "@foxglove/rosmsg2-serialization";

const { FoxgloveClient } = wsProtocol;
const { parse } = rosmsg;
const { MessageReader, MessageWriter } = rosmsg2;

const [url, planText] = process.argv.slice(2);
const plan = JSON.parse(planText ?? "{}");
const SDK_SUBPROTOCOL = "foxglove.sdk.v1"; // what foxglove-sdk 0.30 accepts, offered beside the package's own
const PARAM_B = "/impedance_controller.B";
const PARAM_K = "/impedance_controller.K";
const POTS = "/rig/joint_pots";
const START = "/rig_sim/start";

const out = (obj) => process.stdout.write(JSON.stringify(obj, (_k, v) => (typeof v === "bigint" ? v.toString() : v)) + "\n");
const nowNs = () => BigInt(Math.round((performance.timeOrigin + performance.now()) * 1e6));
const stampNs = (s) => BigInt(s.sec) * 1000000000n + BigInt(s.nanosec);

const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL, SDK_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const channels = new Map(); // channel id -> {topic, reader}
const subs = new Map(); // subscription id -> channel id
const services = new Map(); // name -> {id, reader, writer}
const counts = {};
const decodeErrors = [];
const statuses = [];
const paramValues = [];
const keep = new Set(plan.keep ?? []);
const pots = [];
let potsAtSetB = null;
let sentB = false;
let sentK = false;
let startCalled = false;
let lastPotsAt = 0;
let serverInfo = null;
const t0 = performance.now();

let finished = false;
function done(reason) {
  if (finished) return;
  finished = true;
  out({ event: "summary", reason, server: serverInfo, counts, decode_errors: decodeErrors.slice(0, 20),
        n_decode_errors: decodeErrors.length, statuses, param_values: paramValues, pots });
  client.close();
  process.stdout.write("", () => process.exit(0)); // after every line before it is out (a pipe drains async)
}

client.on("open", () => out({ event: "open", protocol: ws.protocol }));
client.on("error", (e) => out({ event: "error", message: String(e?.message ?? e) }));
client.on("close", () => done("closed"));
client.on("serverInfo", (info) => {
  serverInfo = { name: info.name, capabilities: info.capabilities, supportedEncodings: info.supportedEncodings };
  out({ event: "serverInfo", ...serverInfo });
  client.subscribeParameterUpdates([PARAM_B, PARAM_K]);
  client.getParameters([PARAM_B, PARAM_K], "initial");
});
client.on("status", (s) => { statuses.push({ level: s.level, message: s.message }); out({ event: "status", level: s.level, message: s.message }); });
client.on("parameterValues", (p) => {
  const rec = { id: p.id ?? null, pots_seen: pots.length, parameters: p.parameters };
  paramValues.push(rec);
  out({ event: "parameterValues", ...rec });
});
client.on("advertise", (chs) => {
  for (const ch of chs) {
    let reader = null;
    try {
      if (ch.encoding !== "cdr" || ch.schemaEncoding !== "ros2msg") throw new Error(`encoding ${ch.encoding}/${ch.schemaEncoding}`);
      reader = new MessageReader(parse(ch.schema, { ros2: true }));
    } catch (e) {
      decodeErrors.push({ topic: ch.topic, what: "schema", message: String(e.message) });
    }
    channels.set(ch.id, { topic: ch.topic, reader });
    const wanted = plan.subscribe === "all" || (plan.subscribe ?? []).includes(ch.topic);
    if (wanted && reader) subs.set(client.subscribe(ch.id), ch.id);
  }
  out({ event: "advertise", topics: chs.map((c) => c.topic) });
});
client.on("advertiseServices", (svcs) => {
  for (const s of svcs) {
    const req = parse(s.request.schema, { ros2: true });
    const res = parse(s.response.schema, { ros2: true });
    services.set(s.name, { id: s.id, writer: new MessageWriter(req), reader: new MessageReader(res), type: s.type });
  }
  out({ event: "advertiseServices", services: svcs.map((s) => s.name) });
  maybeStart();
});
client.on("serviceCallResponse", (r) => {
  const svc = [...services.entries()].find(([, s]) => s.id === r.serviceId);
  const msg = svc[1].reader.readMessage(new Uint8Array(r.data.buffer, r.data.byteOffset, r.data.byteLength));
  out({ event: "serviceCallResponse", service: svc[0], response: msg });
});
client.on("serviceCallFailure", (f) => out({ event: "serviceCallFailure", message: f.message }));
client.on("time", (t) => { counts.__time = (counts.__time ?? 0) + 1; });
client.on("message", (m) => {
  const chId = subs.get(m.subscriptionId);
  const ch = channels.get(chId);
  const recv = nowNs();
  let msg;
  try {
    msg = ch.reader.readMessage(new Uint8Array(m.data.buffer, m.data.byteOffset, m.data.byteLength));
  } catch (e) {
    decodeErrors.push({ topic: ch.topic, what: "message", message: String(e.message) });
    return;
  }
  counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
  if (ch.topic === POTS) {
    pots.push([stampNs(msg.header.stamp).toString(), msg.position[0], msg.position[1], recv.toString()]);
    lastPotsAt = performance.now();
    maybeSetParameters();
  }
  if (keep.has(ch.topic)) out({ event: "msg", topic: ch.topic, recv_ns: recv, msg });
});

function maybeStart() {
  if (!plan.call_start || startCalled || !services.has(START)) return;
  startCalled = true;
  const s = services.get(START);
  client.sendServiceCallRequest({ serviceId: s.id, callId: 1, encoding: "cdr", data: s.writer.writeMessage({}) });
  out({ event: "startSent" });
}

function maybeSetParameters() {
  if (plan.set_b && !sentB && pots.length >= (plan.set_b_after ?? 100)) {
    sentB = true;
    potsAtSetB = pots.length;
    out({ event: "setB", pots_seen: pots.length, after_stamp_ns: pots[pots.length - 1][0] });
    client.setParameters([{ name: PARAM_B, value: plan.set_b, type: "float64_array" }], "setB");
  }
  if (plan.set_k && sentB && !sentK && pots.length >= potsAtSetB + 50) {
    sentK = true;
    out({ event: "setK", pots_seen: pots.length });
    client.setParameters([{ name: PARAM_K, value: plan.set_k, type: "float64_array" }], "setK");
  }
}

setInterval(() => {
  const el = (performance.now() - t0) / 1000;
  if (el > (plan.max_s ?? 60)) done("max_s");
  if (lastPotsAt && (performance.now() - lastPotsAt) / 1000 > (plan.idle_end_s ?? 2)) done("idle");
}, 100);
