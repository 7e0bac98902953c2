// The real roslib 2.x client (from the npm registry) against augmap's rosbridge endpoint.
//
// Run by tests/server/test_node_roslib.py, which starts `augmap serve` on 127.0.0.1 with a small
// map and passes:
//   ROSBRIDGE_URL    ws://127.0.0.1:<port>/rosbridge
//   AUGMAP_EDIT_JSON the edit JSON (a std_msgs/String payload) that marks one free cell occupied
//   AUGMAP_EDIT_CELL "ix,iy" of that cell
// Run by hand: ROSBRIDGE_URL=... AUGMAP_EDIT_JSON=... AUGMAP_EDIT_CELL=... node --test
import { afterEach, test } from "node:test";
import assert from "node:assert/strict";
import * as ROSLIB from "roslib";
import WebSocket from "ws";

const URL_ = process.env.ROSBRIDGE_URL;
const EDIT = process.env.AUGMAP_EDIT_JSON;
const CELL = (process.env.AUGMAP_EDIT_CELL || "0,0").split(",").map(Number);
if (!URL_) throw new Error("ROSBRIDGE_URL is not set");

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

const open = new Set();
function connect(url = URL_) {
  return new Promise((resolve, reject) => {
    const ros = new ROSLIB.Ros({ url });
    open.add(ros);
    ros.on("connection", () => resolve(ros));
    ros.on("error", reject);
  });
}
// every connection is closed after each test, passed or failed, so node can exit
afterEach(() => {
  for (const r of open) r.close();
  open.clear();
});

// Resolves with the first message satisfying pred (within ms), collecting all messages seen.
function waitFor(topic, pred, ms = 3000) {
  return new Promise((resolve, reject) => {
    const seen = [];
    const t = setTimeout(() => reject(new Error(`no matching message on ${topic.name} in ${ms} ms (got ${seen.length})`)), ms);
    const cb = (m) => {
      seen.push(m);
      if (pred(m)) {
        clearTimeout(t);
        resolve(m);
      }
    };
    topic.subscribe(cb);
  });
}

function cellOf(msg, ix, iy) {
  return msg.data[iy * msg.info.width + ix];
}

function callService(ros, name, type, req = {}) {
  return new Promise((resolve, reject) => {
    new ROSLIB.Service({ ros, name, serviceType: type }).callService(req, resolve, (e) => reject(new Error(String(e))));
  });
}

// A raw websocket client: every frame kept with its kind (text or binary).
function raw(url = URL_) {
  return new Promise((resolve, reject) => {
    const ws = new WebSocket(url);
    const frames = [];
    ws.on("message", (data, isBinary) => frames.push({ isBinary, text: data.toString("utf8") }));
    ws.on("open", () => resolve({ ws, frames }));
    ws.on("error", reject);
  });
}

test("latched /augmented_map arrives at once, in the ROS 2 encoding, to each new subscriber only", async () => {
  const a = await connect();
  const topicA = new ROSLIB.Topic({ ros: a, name: "/augmented_map", messageType: "nav_msgs/msg/OccupancyGrid" });
  const t0 = Date.now();
  const m = await waitFor(topicA, () => true, 1000);
  assert.ok(Date.now() - t0 < 1000);
  assert.deepEqual(Object.keys(m.header.stamp).sort(), ["nanosec", "sec"]);
  assert.equal(m.header.seq, undefined);
  assert.equal(m.header.frame_id, "map");
  assert.ok(Array.isArray(m.data));
  assert.equal(m.data.length, m.info.width * m.info.height);
  assert.ok(Number.isInteger(m.info.width));
  let extraOnA = 0;
  topicA.subscribe(() => extraOnA++);
  const b = await connect();
  const topicB = new ROSLIB.Topic({ ros: b, name: "/augmented_map", messageType: "nav_msgs/msg/OccupancyGrid" });
  const mb = await waitFor(topicB, () => true, 1000);
  assert.deepEqual(mb.data, m.data);
  await sleep(300);
  assert.equal(extraOnA, 0, "the first connection must not get the second one's latched copy");
  a.close();
  b.close();
});

test("ROS 1 dialect on /rosbridge/ros1, and the two-part type name on the default endpoint", async () => {
  const r1 = await connect(URL_ + "/ros1");
  const m1 = await waitFor(new ROSLIB.Topic({ ros: r1, name: "/map", messageType: "nav_msgs/OccupancyGrid" }), () => true, 1000);
  assert.deepEqual(Object.keys(m1.header.stamp).sort(), ["nsecs", "secs"]);
  assert.equal(typeof m1.header.seq, "number");
  assert.deepEqual(Object.keys(m1.info.map_load_time).sort(), ["nsecs", "secs"]);
  r1.close();
  const r2 = await connect();
  const m2 = await waitFor(new ROSLIB.Topic({ ros: r2, name: "map", messageType: "nav_msgs/OccupancyGrid" }), () => true, 1000);
  assert.equal(m2.info.width, m1.info.width);
  r2.close();
});

test("publish an edit, see the augmented map change, undo over the Trigger service", async () => {
  assert.ok(EDIT, "AUGMAP_EDIT_JSON is not set");
  const [ix, iy] = CELL;
  const ros = await connect();
  const map = new ROSLIB.Topic({ ros, name: "/augmented_map", messageType: "nav_msgs/msg/OccupancyGrid" });
  const before = await waitFor(map, () => true, 1000);
  assert.notEqual(cellOf(before, ix, iy), 100);
  const edits = new ROSLIB.Topic({ ros, name: "/augmap/edits", messageType: "std_msgs/msg/String" });
  const echoed = waitFor(edits, (m) => m.data === EDIT, 3000);
  const changed = waitFor(map, (m) => cellOf(m, ix, iy) === 100, 3000);
  edits.publish({ data: EDIT });
  await changed;
  await echoed; // an accepted edit reaches the topic's subscribers, the sender included
  const restored = waitFor(map, (m) => cellOf(m, ix, iy) === cellOf(before, ix, iy), 3000);
  const res = await callService(ros, "/augmap/undo", "std_srvs/srv/Trigger", {});
  assert.equal(res.success, true);
  assert.equal(typeof res.message, "string");
  await restored;
  ros.close();
});

test("an unknown service fires the failure callback with a string", async () => {
  const ros = await connect();
  await assert.rejects(callService(ros, "/no/such/service", "std_srvs/srv/Trigger"), /does not exist/);
  ros.close();
});

test("/hmd/pose: a PoseStamped without header reaches subscribers with the header filled", async () => {
  const ros = await connect();
  const other = await connect();
  const topic = new ROSLIB.Topic({ ros, name: "/hmd/pose", messageType: "geometry_msgs/msg/PoseStamped" });
  const sub = new ROSLIB.Topic({ ros: other, name: "/hmd/pose", messageType: "geometry_msgs/msg/PoseStamped" });
  const got = waitFor(sub, (m) => Math.abs(m.pose.position.x - 0.75) < 1e-9, 3000);
  await sleep(100);
  topic.publish({ pose: { position: { x: 0.75, y: 0.5, z: 1.6 }, orientation: { x: 0, y: 0, z: 0, w: 1 } } });
  const m = await got;
  assert.ok(m.header.stamp.sec > 1600000000);
  assert.equal(m.header.frame_id, "map");
  ros.close();
  other.close();
});

test("a service advertised by one client is called by another; it fails once the provider leaves", async () => {
  const provider = await connect();
  const caller = await connect();
  const svc = new ROSLIB.Service({ ros: provider, name: "/client_svc", serviceType: "std_srvs/srv/Trigger" });
  await svc.advertiseAsync(async () => ({ success: true, message: "from provider" }));
  await sleep(100);
  const res = await callService(caller, "/client_svc", "std_srvs/srv/Trigger");
  assert.deepEqual(res, { success: true, message: "from provider" });
  provider.close();
  await sleep(200);
  await assert.rejects(callService(caller, "/client_svc", "std_srvs/srv/Trigger"));
  caller.close();
});

test("unsubscribe stops messages; throttle_rate limits them", async () => {
  const pub = await connect();
  const sub = await connect();
  const topic = new ROSLIB.Topic({ ros: pub, name: "/chatter", messageType: "std_msgs/msg/String" });
  topic.advertise();
  const t1 = new ROSLIB.Topic({ ros: sub, name: "/chatter", messageType: "std_msgs/msg/String", throttle_rate: 200 });
  let n = 0;
  t1.subscribe(() => n++);
  await sleep(150);
  for (let i = 0; i < 50; i++) {
    topic.publish({ data: String(i) });
    await sleep(20);
  }
  await sleep(250);
  assert.ok(n >= 3 && n <= 8, `throttled to about 5 messages, got ${n}`);
  t1.unsubscribe();
  const before = n;
  for (let i = 0; i < 15; i++) {
    topic.publish({ data: "x" });
    await sleep(20);
  }
  await sleep(100);
  assert.equal(n, before);
  pub.close();
  sub.close();
});

test("compression png gives the same map as the plain subscription", async () => {
  const ros = await connect();
  const plain = await waitFor(new ROSLIB.Topic({ ros, name: "/costmap", messageType: "nav_msgs/msg/OccupancyGrid" }), () => true, 2000);
  const ros2 = await connect();
  const png = await waitFor(new ROSLIB.Topic({ ros: ros2, name: "/costmap", messageType: "nav_msgs/msg/OccupancyGrid", compression: "png" }), () => true, 2000);
  assert.deepEqual(png.data, plain.data);
  assert.deepEqual(png.info, plain.info);
  ros.close();
  ros2.close();
});

test("a ROS#-style client (ROS 1 build): binary JSON in, text out, ids and topics echoed", async (t) => {
  const { ws, frames } = await raw(URL_ + "/ros1");
  t.after(() => ws.close());
  const send = (o) => ws.send(Buffer.from(JSON.stringify(o), "ascii"), { binary: true });
  send({ op: "subscribe", id: "/map:1", topic: "map", type: "nav_msgs/OccupancyGrid", throttle_rate: 0, queue_length: 1, fragment_size: 2147483647, compression: "none" });
  send({ op: "advertise", id: "/say", topic: "/say", type: "std_msgs/String" });
  send({ op: "subscribe", id: "/say:2", topic: "/say", type: "std_msgs/String", throttle_rate: 0, queue_length: 1, fragment_size: 2147483647, compression: "none" });
  await sleep(100);
  ws.send(Buffer.from(JSON.stringify({ op: "publish", id: "/say", topic: "/say", msg: { data: "Grüße ✓" } }), "utf8"), { binary: true });
  send({ op: "call_service", id: "/augmap/redo:0", service: "/augmap/redo", args: {}, fragment_size: 2147483647, compression: "none" });
  await sleep(500);
  assert.ok(frames.length >= 3);
  assert.ok(frames.every((f) => !f.isBinary), "every outbound frame is text");
  const ops = frames.map((f) => JSON.parse(f.text));
  const map = ops.find((o) => o.op === "publish" && o.topic === "map");
  assert.ok(map, "the map is published with the topic spelled as subscribed");
  assert.equal(typeof map.msg.header.seq, "number");
  const say = frames.find((f) => f.text.includes('"/say"'));
  assert.ok(say.text.includes("\\u00fc") && /^[\x00-\x7f]*$/.test(say.text), "non-ASCII is \\u-escaped");
  const resp = ops.find((o) => o.op === "service_response");
  assert.equal(resp.id, "/augmap/redo:0");
  assert.equal(resp.service, "/augmap/redo");
  assert.equal(resp.result, true);
  assert.equal(typeof resp.values.success, "boolean");
  ws.close();
});

test("invalid JSON, unknown ops and missing fields leave the socket open; no status without set_level", async (t) => {
  const { ws, frames } = await raw();
  t.after(() => ws.close());
  ws.send("{this is not json");
  ws.send(JSON.stringify({ op: "frobnicate" }));
  ws.send(JSON.stringify({ op: "subscribe" }));
  ws.send(JSON.stringify({ op: "publish", topic: "/augmap/edits", msg: { data: "{\"not\": \"an edit\"}" } }));
  await sleep(300);
  assert.equal(ws.readyState, WebSocket.OPEN);
  assert.equal(frames.length, 0, "nothing at all is sent back before set_level");
  ws.send(JSON.stringify({ op: "set_level", level: "error", id: "lvl" }));
  ws.send(JSON.stringify({ op: "frobnicate", id: "bad-op" }));
  await sleep(300);
  const st = frames.map((f) => JSON.parse(f.text)).find((o) => o.op === "status");
  assert.ok(st && st.level === "error" && st.id === "bad-op");
  ws.send(JSON.stringify({ op: "subscribe", topic: "/augmented_map", type: "nav_msgs/msg/OccupancyGrid" }));
  await sleep(500);
  const ops = frames.map((f) => JSON.parse(f.text));
  assert.ok(ops.some((o) => o.op === "publish" && o.topic === "/augmented_map"));
  assert.ok(!ops.some((o) => o.op === "png" || o.op === "fragment"));
  ws.close();
});

// roslib's rosapi helpers, as topic browsers use them
const promised = (f) => new Promise((resolve, reject) => f(resolve, (e) => reject(new Error(String(e)))));

test("rosapi: getTopics, getTopicType, getServices, getServiceType, getNodes answer", async () => {
  const ros = await connect();
  const t = await promised((ok, bad) => ros.getTopics(ok, bad));
  assert.equal(t.topics.length, t.types.length);
  const types = Object.fromEntries(t.topics.map((n, i) => [n, t.types[i]]));
  assert.equal(types["/augmented_map"], "nav_msgs/msg/OccupancyGrid");
  assert.equal(types["/augmap/edits"], "std_msgs/msg/String");
  assert.equal(await promised((ok, bad) => ros.getTopicType("/costmap", ok, bad)), "nav_msgs/msg/OccupancyGrid");
  assert.equal(await promised((ok, bad) => ros.getTopicType("/no/such/topic", ok, bad)), "");
  const grids = await promised((ok, bad) => ros.getTopicsForType("nav_msgs/msg/OccupancyGrid", ok, bad));
  assert.ok(grids.includes("/map") && grids.includes("/augmented_map") && !grids.includes("/robot/pose"));
  const services = await promised((ok, bad) => ros.getServices(ok, bad));
  assert.ok(services.includes("/augmap/undo") && services.includes("/rosapi/topics"), services.join(" "));
  assert.equal(await promised((ok, bad) => ros.getServiceType("/augmap/redo", ok, bad)), "std_srvs/srv/Trigger");
  assert.deepEqual(await promised((ok, bad) => ros.getNodes(ok, bad)), ["/augmap_server"]);
  const d = await promised((ok, bad) => ros.getNodeDetails("/augmap_server", ok, bad));
  assert.ok(d.publishing.includes("/augmented_map") && d.subscribing.includes("/augmap/edits"));
  // a topic this client advertises is listed with its type
  const chatter = new ROSLIB.Topic({ ros, name: "/chatter", messageType: "std_msgs/msg/String" });
  chatter.advertise();
  let type = "";
  for (let i = 0; i < 50 && !type; i++) {
    type = await promised((ok, bad) => ros.getTopicType("/chatter", ok, bad));
    if (!type) await sleep(50);
  }
  assert.equal(type, "std_msgs/msg/String");
});

test("rosapi: getTopicsAndRawTypes gives each type's full definition (ROS 1 Header with seq)", async () => {
  const ros = await connect(URL_.replace(/\/rosbridge$/, "/rosbridge/ros1"));
  const r = await promised((ok, bad) => ros.getTopicsAndRawTypes(ok, bad));
  const i = r.topics.indexOf("/augmented_map");
  assert.ok(i >= 0);
  assert.equal(r.types[i], "nav_msgs/OccupancyGrid");
  const text = r.typedefs_full_text[i];
  assert.ok(text.startsWith("std_msgs/Header header\n"), text);
  assert.ok(text.includes("MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"), text);
  assert.ok(text.includes("MSG: nav_msgs/MapMetaData\n"), text);
});
