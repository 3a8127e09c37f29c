// The Dockerfile passes dockerlint, and every file its stages copy from the build context (the
// repository) exists, so that a build on a clean clone finds them.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { spawnSync } from 'node:child_process';
import { existsSync, readFileSync, writeFileSync, mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';

const deploy = join(dirname(fileURLToPath(import.meta.url)), '..');
const repo = join(deploy, '..');
const dockerfile = join(deploy, 'Dockerfile');
const dockerlint = join(deploy, 'node_modules/.bin/dockerlint');

function lint(path) {
  return spawnSync(dockerlint, [path], { encoding: 'utf8' });
}

test('dockerlint accepts the Dockerfile', () => {
  const r = lint(dockerfile);
  assert.equal(r.status, 0, r.stdout + r.stderr);
});

test('dockerlint refuses a broken Dockerfile (the check can fail)', () => {
  const dir = mkdtempSync(join(tmpdir(), 'relight-dockerlint-'));
  const broken = join(dir, 'Dockerfile');
  try {
    writeFileSync(broken, 'RUN echo no base image\nEXPOSE 8080/sctp\n');
    assert.notEqual(lint(broken).status, 0);
  } finally {
    rmSync(dir, { recursive: true, force: true });
  }
});

test('every COPY from the build context names files of the repository', () => {
  const lines = readFileSync(dockerfile, 'utf8').replace(/\\\n/g, ' ').split('\n');
  const copies = lines
    .map((l) => l.trim())
    .filter((l) => /^COPY\s/i.test(l) && !/--from=/i.test(l))
    .map((l) => l.split(/\s+/).slice(1, -1));
  assert.ok(copies.length >= 5, `${copies.length} COPY lines`);
  // The web stage's sources are relative to its WORKDIR's context: still the repository root.
  for (const sources of copies) {
    for (const source of sources) {
      assert.ok(existsSync(join(repo, source)), `COPY ${source}: not in the repository`);
    }
  }
  // The runtime stage runs as a non-root user and serves the built client and environments.
  const text = readFileSync(dockerfile, 'utf8');
  assert.match(text, /^USER 10001/m);
  assert.match(text, /NVIDIA_DRIVER_CAPABILITIES=[a-z,]*graphics/);
  assert.match(text, /"--web", "\/usr\/share\/relight\/web"/);
  // Every workspace member's manifest is copied: cargo needs them all.
  const members = readFileSync(join(repo, 'Cargo.toml'), 'utf8').match(/members = \[([^\]]*)\]/)[1];
  for (const member of members.match(/"([^"]+)"/g).map((m) => m.slice(1, -1))) {
    assert.ok(
      copies.some((c) => c.some((s) => member === s || member.startsWith(`${s}/`))),
      `workspace member ${member} is not copied`,
    );
  }
});
