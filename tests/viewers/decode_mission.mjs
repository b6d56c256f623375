// Open a mission MCAP file as Foxglove does and decode every message with Foxglove's own decoders.
//
//   node decode_mission.mjs MISSION.mcap   ->  a JSON summary on stdout (tests/test_viewers.py)
//
// Two passes: McapIndexedReader over the file (how Foxglove opens a local file: summary, chunk
// indexes, zstd through @mcap/support's wasm decompressor) decodes every message of every channel
// with message encoding "cdr" and a "ros2msg" schema, through a MessageReader built from
// parse(schema, { ros2: true }); McapStreamReader then reads the file record by record (how
// Foxglove reads a file without an index), with its CRC checks, and counts the messages again.

import { createReadStream } from "node:fs";
import { open } from "node:fs/promises";

import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";
import { loadDecompressHandlers } from "@mcap/support";

const path = process.argv[2];
if (!path) {
  console.error("usage: node decode_mission.mjs MISSION.mcap");
  process.exit(2);
}

const leaf = (topic) => topic.slice(topic.lastIndexOf("/") + 1);
const stampNs = (s) => BigInt(s.sec) * 1_000_000_000n + BigInt(s.nanosec);

function topicStats(topic, channel, schema) {
  return {
    topic,
    schema: schema?.name ?? null,
    schema_encoding: schema?.encoding ?? null,
    message_encoding: channel.messageEncoding,
    count: 0,
    decoded: 0,
    failures: 0,
    first_error: null,
    trailing_bytes: 0,          // messages the decoder finished before the end of the payload
    log_time_backwards: 0,      // in the indexed reader's (log time) order: never, by construction
    stamp_backwards: 0,         // header.stamp smaller than the previous message's on this topic
    first_log_time_ns: null,
    last_log_time_ns: null,
    log_minus_stamp_ns: null,   // [min, max] of log time - header.stamp
  };
}

async function indexedPass(decompressHandlers) {
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(handle), decompressHandlers });
    const topics = {};
    const readers = new Map();  // channel id -> MessageReader | Error
    for (const [id, channel] of reader.channelsById) {
      const schema = reader.schemasById.get(channel.schemaId);
      topics[channel.topic] = topicStats(channel.topic, channel, schema);
      if (channel.messageEncoding !== "cdr" || schema?.encoding !== "ros2msg") continue;
      try {
        const text = new TextDecoder().decode(schema.data);
        readers.set(id, new MessageReader(parse(text, { ros2: true })));
      } catch (err) {
        readers.set(id, err);
      }
    }
    const frames = { tf: new Set(), tf_static: new Set() };
    const children = { tf: new Set(), tf_static: new Set() };
    const edges = { tf: new Set(), tf_static: new Set() };
    const descriptions = [];
    const joints = {};  // name -> {min, max, first, samples}
    let jointMessages = 0;
    let jointMessagesChanged = 0;
    let previousPositions = null;
    const lastStamp = new Map();
    const lastLog = new Map();
    for await (const msg of reader.readMessages()) {
      const channel = reader.channelsById.get(msg.channelId);
      const stats = topics[channel.topic];
      stats.count += 1;
      const logNs = msg.logTime;
      if (stats.first_log_time_ns === null) stats.first_log_time_ns = logNs.toString();
      stats.last_log_time_ns = logNs.toString();
      if (lastLog.has(channel.topic) && logNs < lastLog.get(channel.topic)) stats.log_time_backwards += 1;
      lastLog.set(channel.topic, logNs);
      const messageReader = readers.get(msg.channelId);
      if (messageReader === undefined) continue;
      let value;
      try {
        if (messageReader instanceof Error) throw messageReader;
        value = messageReader.readMessage(msg.data);
      } catch (err) {
        stats.failures += 1;
        stats.first_error ??= `${err?.name ?? "Error"}: ${err?.message ?? err}`;
        continue;
      }
      stats.decoded += 1;
      if (messageReader.lastReadHadTrailingBytes()) stats.trailing_bytes += 1;
      if (value?.header?.stamp) {
        const s = stampNs(value.header.stamp);
        if (lastStamp.has(channel.topic) && s < lastStamp.get(channel.topic)) stats.stamp_backwards += 1;
        lastStamp.set(channel.topic, s);
        const d = logNs - s;
        const range = stats.log_minus_stamp_ns;
        stats.log_minus_stamp_ns = range === null ? [d, d] : [d < range[0] ? d : range[0], d > range[1] ? d : range[1]];
      }
      const name = leaf(channel.topic);
      if (name === "robot_description") descriptions.push(value.data);
      if (name === "tf" || name === "tf_static") {
        for (const t of value.transforms) {
          frames[name].add(t.header.frame_id);
          frames[name].add(t.child_frame_id);
          children[name].add(t.child_frame_id);
          edges[name].add(`${t.header.frame_id} -> ${t.child_frame_id}`);
        }
      }
      if (name === "joint_states") {
        jointMessages += 1;
        const positions = Array.from(value.position);
        if (previousPositions !== null && positions.some((p, i) => p !== previousPositions[i])) jointMessagesChanged += 1;
        previousPositions = positions;
        value.name.forEach((joint, i) => {
          const p = positions[i];
          const j = (joints[joint] ??= { min: p, max: p, first: p, samples: 0 });
          j.min = Math.min(j.min, p);
          j.max = Math.max(j.max, p);
          j.samples += 1;
        });
      }
    }
    for (const stats of Object.values(topics)) {
      if (stats.log_minus_stamp_ns) stats.log_minus_stamp_ns = stats.log_minus_stamp_ns.map(String);
    }
    return {
      profile: reader.header.profile,
      library: reader.header.library,
      statistics_message_count: reader.statistics ? Number(reader.statistics.messageCount) : null,
      attachments: [...reader.attachmentIndexes].map((a) => a.name),
      metadata: [...reader.metadataIndexes].map((m) => m.name),
      topics,
      robot_descriptions: descriptions,
      frames: { tf: [...frames.tf].sort(), tf_static: [...frames.tf_static].sort() },
      child_frames: { tf: [...children.tf].sort(), tf_static: [...children.tf_static].sort() },
      edges: { tf: [...edges.tf].sort(), tf_static: [...edges.tf_static].sort() },
      joint_states: {
        messages: jointMessages,
        messages_with_changed_positions: jointMessagesChanged,
        joints,
        moved: Object.entries(joints).filter(([, j]) => j.max > j.min).map(([n]) => n).sort(),
      },
    };
  } finally {
    await handle.close();
  }
}

async function streamPass(decompressHandlers) {
  const counts = {};
  const topicById = new Map();
  let records = 0;
  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  for await (const chunk of createReadStream(path)) {
    stream.append(new Uint8Array(chunk.buffer, chunk.byteOffset, chunk.byteLength));
    for (let rec; (rec = stream.nextRecord()); ) {
      records += 1;
      if (rec.type === "Channel") topicById.set(rec.id, rec.topic);
      if (rec.type === "Message") {
        const topic = topicById.get(rec.channelId);
        counts[topic] = (counts[topic] ?? 0) + 1;
      }
    }
  }
  return { done: stream.done(), records, counts };
}

const decompressHandlers = await loadDecompressHandlers();
const indexed = await indexedPass(decompressHandlers);
const stream = await streamPass(decompressHandlers);
process.stdout.write(`${JSON.stringify({ file: path, ...indexed, stream })}\n`);
