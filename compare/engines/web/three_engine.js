// three.js (r187, pinned in package.json) as an envmap-compare engine: window.envmapRender(job).
//
// job: {technique: "background" | "standard" | "probe" | "transmission", width, height,
//       camera: {origin, target, up, fov_y, near, far} (degrees, world units),
//       environment: {key, size, url (raw float32 RGBA, 6 faces in three's order; fetched once per key)},
//       scene: URL of the exported glTF or null, materials: {object name: {kind, roughness, ior, thickness}},
//       params: {probe_size}, readback: URL}
// POSTs the pixels to job.readback (raw float32 RGBA rows bottom-up) and returns {width, height, timing: {...}}.
// The frame renders with no tone mapping into a FloatType target (linear values).
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { fetchFloats, postFloats, since, objectOf, glRenderer } from "./common.js";

const canvas = document.createElement("canvas");
canvas.width = canvas.height = 1;
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, alpha: false });
renderer.toneMapping = THREE.NoToneMapping;
renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
const pmrem = new THREE.PMREMGenerator(renderer);
renderer.setOpaqueSort(fileOrder);
const environments = new Map();   // key -> {cube, pmrem}
const scenes = new Map();         // scene URL + technique -> THREE.Group (materials set for the technique)
const loader = new GLTFLoader();

function cubeTexture(size, floats) {
    const faces = [];
    const n = size * size * 4;
    for (let f = 0; f < 6; f++) {
        const face = new THREE.DataTexture(floats.subarray(f * n, (f + 1) * n), size, size,
                                           THREE.RGBAFormat, THREE.FloatType);
        faces.push(face);
    }
    const cube = new THREE.CubeTexture(faces);
    cube.format = THREE.RGBAFormat;
    cube.type = THREE.FloatType;
    cube.minFilter = THREE.LinearFilter;
    cube.magFilter = THREE.LinearFilter;
    cube.generateMipmaps = false;
    cube.colorSpace = THREE.LinearSRGBColorSpace;
    cube.needsUpdate = true;
    return cube;
}

async function environment(job) {
    const env = job.environment;
    if (!environments.has(env.key)) {
        const cube = cubeTexture(env.size, await fetchFloats(env.url));
        environments.set(env.key, { cube, pmrem: pmrem.fromCubemap(cube).texture });
    }
    return environments.get(env.key);
}

// The glTF's materials as three's GLTFLoader makes them: a mirror is a MeshStandardMaterial (metalness 1,
// roughness), glass a MeshPhysicalMaterial with transmission, ior and thickness (KHR_materials_*), a
// texture a MeshBasicMaterial (KHR_materials_unlit). Each mesh is tagged with its object's kind.
function setMaterials(root, job) {
    root.traverse(node => {
        if (!node.isMesh) return;
        const name = objectOf(node, job.materials);
        node.userData.envmapKind = name === null ? null : job.materials[name].kind;
        if (node.material && "envMapIntensity" in node.material) node.material.envMapIntensity = 1;
    });
}

// The opaque meshes drawn in the glTF file's order. three's own order (painterSortStable) is by
// material id, which GLTFLoader hands out as each material's textures finish loading: a race between
// the fetches and image decodes, which decides the pixels on an edge two walls share (depth ties).
// This is three's comparison with the material's glTF index in place of its id, and the mesh's
// place in the scene graph in place of the object id (also handed out as loads finish); every mesh
// drawn here is the glTF's (sceneFor tags it), three's ids stand in for any other.
function fileOrder(a, b) {
    const order = item => item.object.userData.envmapOrder ?? [item.material.id, item.id];
    if (a.groupOrder !== b.groupOrder) return a.groupOrder - b.groupOrder;
    if (a.renderOrder !== b.renderOrder) return a.renderOrder - b.renderOrder;
    const [materialA, meshA] = order(a), [materialB, meshB] = order(b);
    if (materialA !== materialB) return materialA - materialB;
    if (a.materialVariant !== b.materialVariant) return a.materialVariant - b.materialVariant;
    if (a.z !== b.z) return a.z - b.z;
    return meshA - meshB;
}

async function sceneFor(job) {
    const key = `${job.scene} ${job.technique}`;
    if (!scenes.has(key)) {
        const root = new THREE.Group();
        if (job.scene) {
            const gltf = await loader.loadAsync(job.scene);
            let place = 0;
            gltf.scene.traverse(node => {
                const index = node.isMesh ? gltf.parser.associations.get(node.material)?.materials : undefined;
                if (index !== undefined) node.userData.envmapOrder = [index, place++];
            });
            root.add(gltf.scene);
        }
        setMaterials(root, job);
        scenes.set(key, root);
    }
    return scenes.get(key);
}

// three's dynamic reflection probe: a CubeCamera at the object's centre captures the scene without
// the object (other objects and the environment), PMREM-filtered, as the object's envMap. A static
// scene is captured once (as our own probe methods bake theirs in prepare): the first frame of a
// scene and probe size captures, the frames after it reuse the capture. Returns the seconds it took.
const probes = new Map();         // mesh uuid -> {camera, target, pmremTarget, size}
function captureProbes(scene, root, size) {
    const start = performance.now();
    root.traverse(node => {
        if (!node.isMesh || node.userData.envmapKind !== "mirror") return;
        let probe = probes.get(node.uuid);
        if (probe && probe.size === size) return;                  // captured: the scene is static
        if (probe) { probe.target.dispose(); if (probe.pmremTarget) probe.pmremTarget.dispose(); }
        const target = new THREE.WebGLCubeRenderTarget(size, { type: THREE.FloatType, generateMipmaps: false });
        probe = { size, target, camera: new THREE.CubeCamera(0.001, 1e4, target), pmremTarget: null };
        probes.set(node.uuid, probe);
        const box = new THREE.Box3().setFromObject(node);
        box.getCenter(probe.camera.position);
        node.visible = false;
        probe.camera.update(renderer, scene);
        node.visible = true;
        probe.pmremTarget = pmrem.fromCubemap(probe.target.texture, probe.pmremTarget);
        node.material.envMap = probe.pmremTarget.texture;
        node.material.needsUpdate = true;
    });
    return since(start);
}

let target = null;
window.envmapRender = async job => {
    const timing = {};
    let start = performance.now();
    const env = await environment(job);
    const root = await sceneFor(job);
    timing.load_s = since(start);
    start = performance.now();
    const scene = new THREE.Scene();
    scene.background = env.cube;
    scene.environment = job.technique === "background" ? null : env.pmrem;
    scene.add(root);
    const c = job.camera;
    const camera = new THREE.PerspectiveCamera(c.fov_y, job.width / job.height, c.near, c.far);
    camera.position.fromArray(c.origin);
    camera.up.fromArray(c.up);
    camera.lookAt(new THREE.Vector3().fromArray(c.target));
    camera.updateMatrixWorld();
    if (job.technique === "probe") timing.capture_s = captureProbes(scene, root, job.params.probe_size);
    if (!target || target.width !== job.width || target.height !== job.height) {
        if (target) target.dispose();
        target = new THREE.WebGLRenderTarget(job.width, job.height, {
            type: THREE.FloatType, format: THREE.RGBAFormat, minFilter: THREE.NearestFilter,
            magFilter: THREE.NearestFilter, generateMipmaps: false, depthBuffer: true });
        target.texture.colorSpace = THREE.LinearSRGBColorSpace;
    }
    renderer.setRenderTarget(target);
    renderer.render(scene, camera);
    const pixels = new Float32Array(job.width * job.height * 4);
    renderer.readRenderTargetPixels(target, 0, 0, job.width, job.height, pixels);
    renderer.setRenderTarget(null);
    scene.remove(root);
    timing.render_s = since(start);
    start = performance.now();
    await postFloats(job.readback, pixels);
    timing.post_s = since(start);
    return { width: job.width, height: job.height, timing };
};

window.envmapInfo = { renderer: glRenderer(renderer.getContext()), three: THREE.REVISION };
window.envmapReady = renderer.extensions.has("EXT_color_buffer_float") ? true
    : "WebGL2 has no EXT_color_buffer_float: no float render target";
