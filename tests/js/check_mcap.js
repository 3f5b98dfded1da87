// Reads an MCAP file with @mcap/core, validates every JSON message against its channel's schema,
// and checks that foxglove.* messages carry exactly the field names Foxglove defines.
// Usage: node check_mcap.js FILE FIELDS_JSON. Prints one JSON summary line.
const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { FileHandleReadable } = require("@mcap/nodejs");
const Ajv2020 = require("ajv/dist/2020").default;
const fzstd = require("fzstd");

async function main() {
  const [file, fieldsJson] = process.argv.slice(2);
  const fields = JSON.parse(fieldsJson);
  const handle = await fs.open(file, "r");
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers: { zstd: (data, size) => fzstd.decompress(data, new Uint8Array(Number(size))) },
  });
  const ajv = new Ajv2020({ strict: false, allErrors: false });
  const validators = new Map();
  for (const [id, schema] of reader.schemasById) {
    validators.set(id, ajv.compile(JSON.parse(new TextDecoder().decode(schema.data))));
  }
  const counts = {};
  const invalid = [];
  const wrongFields = [];
  const decoder = new TextDecoder();
  for await (const message of reader.readMessages()) {
    const channel = reader.channelsById.get(message.channelId);
    const schema = reader.schemasById.get(channel.schemaId);
    counts[schema.name] = (counts[schema.name] ?? 0) + 1;
    const value = JSON.parse(decoder.decode(message.data));
    const validate = validators.get(channel.schemaId);
    if (!validate(value) && invalid.length < 5) {
      invalid.push({ topic: channel.topic, errors: validate.errors });
    }
    const expected = fields[schema.name];
    if (expected) {
      const got = Object.keys(value).sort().join(",");
      if (got !== [...expected].sort().join(",") && wrongFields.length < 5) {
        wrongFields.push({ schema: schema.name, got });
      }
    }
  }
  await handle.close();
  console.log(JSON.stringify({ counts, invalid, wrongFields, channels: reader.channelsById.size }));
}

main().catch((err) => {
  console.error(String(err));
  process.exit(1);
});
