// Reads an MCAP file with @mcap/core, validates every JSON message against its channel's schema,
// decodes every protobuf message with the FileDescriptorSet in its schema record (with protobufjs,
// as Foxglove does), and checks that foxglove.* messages carry exactly the field names Foxglove
// defines. Usage: node check_mcap.js FILE FIELDS_JSON. Prints one JSON summary line, with the
// bytes of image data that foxglove.CompressedImage messages hold.
const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { FileHandleReadable } = require("@mcap/nodejs");
const Ajv2020 = require("ajv/dist/2020").default;
const fzstd = require("fzstd");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

// A function from a message's bytes to [value, error], for the schema's encoding.
function decoderFor(ajv, schema) {
  if (schema.encoding === "protobuf") {
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
    const type = root.lookupType(schema.name);
    return (data) => {
      const value = type.toObject(type.decode(data), { defaults: true });
      return [value, type.verify(value)];
    };
  }
  const text = new TextDecoder();
  const validate = ajv.compile(JSON.parse(text.decode(schema.data)));
  return (data) => {
    const value = JSON.parse(text.decode(data));
    return [value, validate(value) ? null : validate.errors];
  };
}

async function main() {
  const [file, fieldsJson] = process.argv.slice(2);
  const fields = JSON.parse(fieldsJson);
  const handle = await fs.open(file, "r");
  const reader = await McapIndexedReader.Initialize({
    readable: new FileHandleReadable(handle),
    decompressHandlers: { zstd: (data, size) => fzstd.decompress(data, new Uint8Array(Number(size))) },
  });
  const ajv = new Ajv2020({ strict: false, allErrors: false });
  const decoders = new Map();
  for (const [id, schema] of reader.schemasById) {
    decoders.set(id, decoderFor(ajv, schema));
  }
  const counts = {};
  const invalid = [];
  const wrongFields = [];
  let imageBytes = 0;
  for await (const message of reader.readMessages()) {
    const channel = reader.channelsById.get(message.channelId);
    const schema = reader.schemasById.get(channel.schemaId);
    counts[schema.name] = (counts[schema.name] ?? 0) + 1;
    const [value, errors] = decoders.get(channel.schemaId)(message.data);
    if (errors && invalid.length < 5) {
      invalid.push({ topic: channel.topic, errors });
    }
    if (schema.name === "foxglove.CompressedImage") {
      imageBytes += value.data.length;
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
  console.log(JSON.stringify({ counts, invalid, wrongFields, imageBytes, channels: reader.channelsById.size }));
}

main().catch((err) => {
  console.error(String(err));
  process.exit(1);
});
