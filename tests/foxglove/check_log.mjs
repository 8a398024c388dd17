// Reads an MCAP log the way Foxglove and Lichtblick do and reports every problem they would hit.
//
//   node check_log.mjs LOG [--modules DIR] [--sample N]
//
// - @mcap/core's McapIndexedReader (what the apps use for an indexed file) and McapStreamReader
//   (their fallback) must both read every message, the same ones;
// - every channel's JSON schema must parse under the rules of the apps' JSON-schema parser
//   (Lichtblick packages/mcap-support/src/parseJsonSchema.ts, as in Foxglove Studio): an object
//   at the root, exactly one "type" per field (or a "oneOf" of number consts), no "null" type,
//   array items of one scalar type or an object (no array of arrays);
// - sampled messages must validate (ajv) against their embedded schema and, for foxglove.*
//   schemas, against the official schema of that name from @foxglove/schemas, which the
//   embedded one must equal.
// Prints one JSON report on stdout; exit status 1 if any problem was found, 2 on bad usage.

import { createRequire } from "node:module";
import { open, readFile } from "node:fs/promises";
import path from "node:path";
import { fileURLToPath } from "node:url";

const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args.splice(i, 2)[1] : dflt;
};
const modules = opt("--modules", path.join(path.dirname(fileURLToPath(import.meta.url)), "node_modules"));
const sampleN = Number(opt("--sample", "200"));
if (args.length !== 1) {
  console.error("usage: node check_log.mjs LOG [--modules DIR] [--sample N]");
  process.exit(2);
}
const logPath = args[0];
const require = createRequire(path.join(modules, "noop.js"));
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const Ajv = require("ajv");
const official = require("@foxglove/schemas/jsonschema");

const problems = [];
const problem = (what) => problems.push(what);
const decompressHandlers = await loadDecompressHandlers();
const text = new TextDecoder();

// --- the apps' JSON-schema rules (parseJsonSchema.ts) -----------------------------------------
function schemaRules(schema, where, out) {
  if (schema.type !== "object") {
    out.push(`${where}: expected "type": "object", got ${JSON.stringify(schema.type)}`);
    return;
  }
  for (const [name, field] of Object.entries(schema.properties ?? {})) {
    const at = `${where}.${name}`;
    if (Array.isArray(field.oneOf)) {
      if (!field.oneOf.every((alt) => typeof alt.const === "number")) {
        out.push(`${at}: oneOf alternatives must have number values`);
      }
      continue;
    }
    switch (field.type) {
      case "boolean":
      case "number":
      case "integer":
        break;
      case "string":
        if (field.contentEncoding !== undefined && field.contentEncoding !== "base64") {
          out.push(`${at}: unsupported contentEncoding ${JSON.stringify(field.contentEncoding)}`);
        }
        break;
      case "object":
        schemaRules(field, at, out);
        break;
      case "array": {
        const item = field.items ?? {};
        if (["boolean", "number", "integer"].includes(item.type)) break;
        if (item.type === "string") {
          if (item.contentEncoding !== undefined) out.push(`${at}[]: contentEncoding in an array`);
          break;
        }
        if (item.type === "object") {
          schemaRules(item, `${at}[]`, out);
          break;
        }
        out.push(`${at}: unsupported type ${JSON.stringify(item.type)} for array items`);
        break;
      }
      default:
        out.push(`${at}: unsupported type ${JSON.stringify(field.type)}`);
    }
  }
}

// --- reading ------------------------------------------------------------------------------
const handle = await open(logPath, "r");
const size = (await handle.stat()).size;
const readable = {
  size: async () => BigInt(size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await handle.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};

const topics = {}; // topic -> report entry
const samples = {}; // topic -> [{logTime, data}] (indexed reader)
let indexed;
try {
  indexed = await McapIndexedReader.Initialize({ readable, decompressHandlers });
} catch (err) {
  problem(`McapIndexedReader.Initialize: ${err.message}`);
}

const schemaOf = {}; // topic -> {name, encoding, data}
if (indexed) {
  for (const ch of indexed.channelsById.values()) {
    const sch = indexed.schemasById.get(ch.schemaId);
    schemaOf[ch.topic] = sch;
    topics[ch.topic] = {
      message_encoding: ch.messageEncoding,
      schema_name: sch?.name,
      schema_encoding: sch?.encoding,
      indexed: 0,
      stream: 0,
      validated: 0,
      validated_official: 0,
    };
  }
  const counts = {};
  for (const ch of indexed.channelsById.values()) counts[ch.topic] = 0;
  let prev = -1n;
  try {
    for await (const msg of indexed.readMessages()) {
      const topic = indexed.channelsById.get(msg.channelId).topic;
      if (msg.logTime < prev) problem(`indexed reader: log times go back at ${topic}`);
      prev = msg.logTime;
      topics[topic].indexed += 1;
      counts[topic] += 1;
      (samples[topic] ??= []).push({ logTime: msg.logTime, data: msg.data });
    }
  } catch (err) {
    problem(`McapIndexedReader.readMessages: ${err.message}`);
  }
  const stats = indexed.statistics;
  if (stats) {
    for (const [id, n] of stats.channelMessageCounts) {
      const topic = indexed.channelsById.get(id).topic;
      if (BigInt(topics[topic].indexed) !== n) {
        problem(`${topic}: statistics say ${n} messages, the indexed reader read ${topics[topic].indexed}`);
      }
    }
  }
}

// streaming reader, fed in 1 MiB pieces as the apps feed it from a file
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
const streamChannels = new Map();
const streamData = {}; // topic -> Map(logTime -> [data])
try {
  const fh = await open(logPath, "r");
  const piece = new Uint8Array(1 << 20);
  let done = false;
  for (let pos = 0; !done; ) {
    const { bytesRead } = await fh.read(piece, 0, piece.length, pos);
    pos += bytesRead;
    if (bytesRead === 0) break;
    stream.append(piece.slice(0, bytesRead));
    for (let rec; (rec = stream.nextRecord()) !== undefined; ) {
      if (rec.type === "Channel") streamChannels.set(rec.id, rec);
      else if (rec.type === "Message") {
        const topic = streamChannels.get(rec.channelId).topic;
        topics[topic] ??= { indexed: 0, stream: 0, validated: 0, validated_official: 0 };
        topics[topic].stream += 1;
        const m = (streamData[topic] ??= new Map());
        const key = rec.logTime.toString();
        if (!m.has(key)) m.set(key, []);
        m.get(key).push(rec.data);
      } else if (rec.type === "Footer") done = true;
    }
  }
  await fh.close();
  if (!stream.done()) problem("McapStreamReader: the file ended before its footer");
} catch (err) {
  problem(`McapStreamReader: ${err.message}`);
}
for (const [topic, t] of Object.entries(topics)) {
  if (indexed && t.indexed !== t.stream) {
    problem(`${topic}: indexed reader read ${t.indexed} messages, streaming reader ${t.stream}`);
  }
}

// --- schemas and messages -------------------------------------------------------------------
const ajv = new Ajv({ allErrors: true, strict: false });
const sameBytes = (a, b) => a.length === b.length && a.every((x, i) => x === b[i]);
for (const [topic, sch] of Object.entries(schemaOf)) {
  const t = topics[topic];
  if (t.message_encoding !== "json" || sch?.encoding !== "jsonschema") {
    problem(`${topic}: message encoding ${t.message_encoding}, schema encoding ${sch?.encoding}`);
    continue;
  }
  let schema;
  try {
    schema = JSON.parse(text.decode(sch.data));
  } catch (err) {
    problem(`${topic}: schema ${sch.name} is not JSON (${err.message})`);
    continue;
  }
  const rules = [];
  schemaRules(schema, sch.name, rules);
  t.schema_rule_problems = rules;
  rules.forEach((r) => problem(`${topic}: ${r}`));
  let validate, validateOfficial;
  try {
    validate = ajv.compile(schema);
  } catch (err) {
    problem(`${topic}: schema ${sch.name} does not compile (${err.message})`);
    continue;
  }
  if (sch.name.startsWith("foxglove.")) {
    const ref = official[sch.name.slice("foxglove.".length)];
    if (ref === undefined) problem(`${topic}: no official schema named ${sch.name}`);
    else {
      validateOfficial = ajv.compile(ref);
      if (JSON.stringify(schema) !== JSON.stringify(ref)) {
        problem(`${topic}: the embedded ${sch.name} differs from @foxglove/schemas'`);
      }
    }
  }
  const all = samples[topic] ?? [];
  const step = Math.max(1, Math.floor(all.length / sampleN));
  for (let i = 0; i < all.length; i += step) {
    const { logTime, data } = all[i];
    const twin = streamData[topic]?.get(logTime.toString()) ?? [];
    if (!twin.some((d) => sameBytes(d, data))) {
      problem(`${topic} @${logTime}: the streaming reader has other bytes for this message`);
    }
    let msg;
    try {
      msg = JSON.parse(text.decode(data));
    } catch (err) {
      problem(`${topic} @${logTime}: not JSON (${err.message})`);
      continue;
    }
    if (!validate(msg)) {
      problem(`${topic} @${logTime}: ${ajv.errorsText(validate.errors)}`);
    } else t.validated += 1;
    if (validateOfficial) {
      if (!validateOfficial(msg)) {
        problem(`${topic} @${logTime} (official ${sch.name}): ${ajv.errorsText(validateOfficial.errors)}`);
      } else t.validated_official += 1;
    }
  }
}
await handle.close();

const pkg = (name) => JSON.parse(readFileSyncSafe(path.join(modules, name, "package.json"))).version;
function readFileSyncSafe(p) {
  return require("node:fs").readFileSync(p, "utf8");
}
const report = {
  log: logPath,
  versions: Object.fromEntries(
    ["@mcap/core", "@mcap/support", "@foxglove/schemas", "ajv"].map((n) => [n, pkg(n)]),
  ),
  topics,
  problems: problems.slice(0, 200),
  problem_count: problems.length,
};
process.stdout.write(JSON.stringify(report, (k, v) => (typeof v === "bigint" ? v.toString() : v), 1) + "\n");
process.exit(problems.length ? 1 : 0);
