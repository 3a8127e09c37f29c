// Decodes the CC0 `@pmndrs/assets` npm package (every file is a JS module exporting a base64 data URL)
// into the plain files that `scenes/assets` commits:
//   - models/*.glb are Draco-compressed (KHR_draco_mesh_compression), which the Rust `gltf` crate
//     refuses: they are decoded and rewritten as plain glTF (JSON + .bin).
//   - hdri/*.exr are written out byte for byte (DWAB-compressed half floats). Their negative texels are
//     clamped to zero at load time by relight-scenes, which warns about them.
//
// Run once:  cd scenes/tools && npm install && node decode-pmndrs-assets.mjs
import { readFile, writeFile, mkdir } from 'node:fs/promises';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { NodeIO } from '@gltf-transform/core';
import { KHRDracoMeshCompression, ALL_EXTENSIONS } from '@gltf-transform/extensions';
import draco3d from 'draco3dgltf';

const here = dirname(fileURLToPath(import.meta.url));
const pkg = join(here, 'node_modules', '@pmndrs', 'assets');
const out = join(here, '..', 'assets');

const MODELS = ['bunny', 'suzi'];
const ENVS = ['sunset', 'studio', 'city', 'apartment'];

async function decodeModule(path) {
  const text = await readFile(path, 'utf8');
  const m = text.match(/data:[^;]+;base64,([A-Za-z0-9+/=]+)/);
  if (!m) throw new Error(`${path}: no base64 data URL`);
  return Buffer.from(m[1], 'base64');
}

const io = new NodeIO()
  .registerExtensions(ALL_EXTENSIONS)
  .registerDependencies({ 'draco3d.decoder': await draco3d.createDecoderModule() });

await mkdir(join(out, 'models'), { recursive: true });
await mkdir(join(out, 'envs'), { recursive: true });
for (const name of MODELS) {
  const glb = await decodeModule(join(pkg, 'models', `${name}.glb.js`));
  const doc = await io.readBinary(new Uint8Array(glb));
  // Drop the compression extension: writing now emits plain accessors.
  for (const ext of doc.getRoot().listExtensionsUsed()) {
    if (ext.extensionName === KHRDracoMeshCompression.EXTENSION_NAME) ext.dispose();
  }
  await io.write(join(out, 'models', `${name}.gltf`), doc);
  console.log(`models/${name}.gltf`);
}
for (const name of ENVS) {
  const exr = await decodeModule(join(pkg, 'hdri', `${name}.exr.js`));
  await writeFile(join(out, 'envs', `${name}.exr`), exr);
  console.log(`envs/${name}.exr (${exr.length} bytes)`);
}
